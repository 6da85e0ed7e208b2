"""A compiled master loop for diagrams of FMI 2.0 co-simulation FMUs.

When every block of a run is an :class:`~components.fmi.block.FMUBlock` of FMI 2.0
whose ports are real scalars in (real runs out), wired plainly or through a
:class:`~components.fmi.ssp.LinearTransform`, under Gauss-Seidel or Jacobi at one
rate, with no hybrid automaton, no event location and no recorded variable other than
outputs, the master hands its macro steps to ``k_fmu_steps`` (``loop.c``): the wiring,
the inputs sent when they changed (``fmi2SetReal``), ``fmi2GetReal``, ``fmi2DoStep``,
the output check and the recording, in the master's own order, thousands of steps per
call (:func:`hycosim.automaton.master.register_loop`). The loop is written per diagram
shape (:func:`shape_code`: the wiring, the calls and the recorded signals as
straight-line C) and compiled once per shape (cached). Once a block's inputs are
sent, only its wired ones are sent again (an unconnected input keeps its value). The
FMUs are called through the same function pointers the blocks use, with the same
values, so the trace is the same
(``tests/components/fmi/test_fmu_fast_path.py`` compares them); a bad status, a
non-finite output or a termination comes back to Python, which raises what the
master's own loop raises. Any other diagram runs the master's loop.

``HYCOSIM_KERNEL_OFF=fmu_loop`` (or ``HYCOSIM_KERNEL=numpy``) switches it off; without
a C compiler the master's loop runs. ``trace.meta["compiled_loop"]`` says when it ran.
The cost: ``studies/benchmarks/fmu_loop.py`` against a C loop of the same FMUs.
"""

from __future__ import annotations

import ctypes
import hashlib
import sys
from pathlib import Path
from typing import Any

import numpy as np
from hycosim.automaton.master import register_loop
from hycosim.automaton.native import Signature, choose, compile_library, header

__all__ = ["STEPS", "FMULoop", "fmu_loop", "shape_code"]

HERE = Path(__file__).resolve().parent

#: ``k_fmu_steps``'s arguments (see ``loop.c`` for the tables' layout).
STEPS = Signature(
    "k_fmu_steps",
    "int nb; int gs; int check; int every; int nrec; int step_first; int64_t k0; "
    "int64_t k1; int64_t n_steps; int64_t row; double t0; double h; const int64_t *blk; "
    "int64_t *sent; const int64_t *in_at; double *uval; const int64_t *wsrc; "
    "const double *wlin; const int64_t *rec; int64_t *info")
_WORDS = 14  # per block in ``blk`` (loop.c)

_CODES = {1: "fmi2SetReal", 2: "fmi2GetReal", 4: "fmi2SetReal"}
# beyond these the generated code grows past what is worth compiling per diagram
_MAX_BLOCKS, _MAX_RECORDS, _MAX_SLOTS = 64, 512, 1024


def _macro(name: str, lines: list[str]) -> str:
    body = "".join(f" \\\n    {line}" for line in lines)
    return f"#define {name}{body}\n"


def shape_code(blk: np.ndarray, in_at: np.ndarray, wsrc: np.ndarray, rec: np.ndarray, *,
               gs: bool, check: bool, every: int) -> str:
    """The passes of ``loop.c`` for one diagram's shape (``fmu_loop_shape.h``).

    Parameters
    ----------
    blk, in_at, wsrc, rec : numpy.ndarray
        The tables of ``k_fmu_steps`` (see ``loop.c``): only their structure is used
        (``blk``'s counts and feedthrough, the wiring, the recorded signals' sources
        and widths), not the addresses and factors in them, which each call reads.
    gs : bool
        Gauss-Seidel (else Jacobi).
    check : bool
        Whether the outputs are checked for non-finite values.
    every : int
        The master's ``record_every`` (1: every step recorded, no test).

    Returns
    -------
    str
        C macros (``UNPACK``, ``OUTPUT_PASS``, ``CHECK``, ``RECORDED``, ``RECORD``,
        ``STEP_PASS``, ``ALL_SENT``, ``STEADY_OUTPUT_PASS``, ``STEADY_STEP_PASS``): the
        same text for diagrams of the same shape, so they share one build.
    """
    unpack: list[str] = []
    record: list[str] = []
    test: list[str] = []
    held_of, wired_of = [], []
    for j in range(len(blk)):
        lo, hi = int(in_at[j]), int(in_at[j + 1])
        held_of.append([i for i in range(lo, hi) if wsrc[i, 0] < 0])
        wired_of.append([i for i in range(lo, hi) if wsrc[i, 0] >= 0])

    def send(j: int, code: str, vr: str, n: int, buf: str) -> str:
        return (f"st = s{j}(c{j}, {vr}, {n}, {buf}); "
                f"if (st > 1) return fail(a, {code}, k, {j}, st, recorded);")

    def push(j: int, code: str, wire: bool, steady: bool) -> list[str]:
        # block j's inputs (wired from their sources, or as held when not ``wire``)
        # sent when one changed or the block's inputs are not sent (see _push_inputs;
        # ``steady``: they are)
        n_in, held, wired = int(blk[j, 6]), held_of[j], wired_of[j]
        if not n_in or (steady and not wired):
            return []
        lines = ["ch = 0;"] if wired else []
        for q, i in enumerate(wired):
            sb, off, lin, idx = (int(v) for v in wsrc[i])
            if wire:
                src = f"o{sb}[{off}] * a{i} + b{i}" if lin else f"o{sb}[{off}]"
                lines.append(f"x = {src}; uval[{i}] = x; ch |= x != i{j}[{idx}]; "
                             f"i{j}[{idx}] = x;" + (f" w{j}[{q}] = x;" if held else ""))
            else:
                lines.append(f"x = uval[{i}]; ch |= x != i{j}[{idx}]; i{j}[{idx}] = x;")
        if not steady:
            first = " ".join(f"i{j}[{int(wsrc[i, 3])}] = uval[{i}];" for i in held)
            lines.append(f"if (!sent[{j}]) {{ {first} "
                         f"{send(j, code, f'vi{j}', n_in, f'i{j}')} sent[{j}] = 1; }}")
        if wired:
            also = "" if steady else "else "
            if wire and held:  # the wired ones alone: the others keep their values
                lines.append(f"{also}if (ch) {{ "
                             f"{send(j, code, f'vw{j}', len(wired), f'w{j}')} }}")
            else:
                lines.append(f"{also}if (ch) {{ {send(j, code, f'vi{j}', n_in, f'i{j}')} }}")
        return lines

    def passes(steady: bool) -> tuple[list[str], list[str]]:
        # the output and step passes; ``steady``: from step 1 on, every block's inputs
        # sent (they stay sent)
        out: list[str] = []
        step: list[str] = []
        for j in range(len(blk)):
            n_out, ft = int(blk[j, 9]), bool(blk[j, 10])
            # the output pass: a feedthrough block's inputs wired now (Gauss-Seidel) or
            # as the step pass left them (Jacobi: already sent, but before the first
            # step); each block's part of a pass says first that it is being called
            first = len(out)
            if ft and gs:
                out += push(j, "SET_OUTPUT", True, steady)
            elif ft and not steady:
                held = push(j, "SET_OUTPUT", False, steady)
                if held:
                    out += ["if (k == 0) {", *held, "}"]
            if n_out:
                out.append(f"st = g{j}(c{j}, vo{j}, {n_out}, o{j}); "
                           f"if (st > 1) return fail(a, GET, k, {j}, st, recorded);")
            if len(out) > first:
                out.insert(first, f"CALLING({j});")
            step.append(f"CALLING({j});")
            # the step pass: under Gauss-Seidel a feedthrough block's inputs were wired
            # and sent in the output pass and have not changed since
            if not (gs and ft):
                step += push(j, "SET_STEP", True, steady)
            step.append(f"st = d{j}(c{j}, t, h, 1); "
                        f"if (st > 1) return fail(a, DO_STEP, k, {j}, st, recorded);")
        return out, step

    for j in range(len(blk)):
        n_in, n_out = int(blk[j, 6]), int(blk[j, 9])
        unpack += [f"void *c{j} = PTR(void *, {j}, COMP);",
                   f"do_step_t d{j} = PTR(do_step_t, {j}, STEP);"]
        if n_in:
            unpack += [f"set_real_t s{j} = PTR(set_real_t, {j}, SET);",
                       f"const unsigned int *vi{j} = PTR(const unsigned int *, {j}, VR_IN);",
                       f"double *i{j} = PTR(double *, {j}, BUF_IN);"]
            if wired_of[j] and held_of[j]:
                unpack += [f"const unsigned int *vw{j} = PTR(const unsigned int *, {j}, VR_W);",
                           f"double *w{j} = PTR(double *, {j}, BUF_W);"]
            for i in wired_of[j]:
                if wsrc[i, 2] > 0:
                    unpack.append(f"const double a{i} = wlin[{2 * i}], b{i} = wlin[{2 * i + 1}];")
        if n_out:
            unpack += [f"get_real_t g{j} = PTR(get_real_t, {j}, GETF);",
                       f"const unsigned int *vo{j} = PTR(const unsigned int *, {j}, VR_OUT);",
                       f"double *o{j} = PTR(double *, {j}, BUF_OUT);"]
    out, step = passes(False)
    steady_out, steady_step = passes(True)
    all_sent = " && ".join(f"sent[{j}]" for j in range(len(blk)) if blk[j, 6]) or "1"
    outputs = [(j, int(blk[j, 9])) for j in range(len(blk)) if blk[j, 9]]
    if check and outputs:
        # the outputs' sum less itself is 0 when they are finite (but for an overflow,
        # which the test one by one then clears), NaN when one is inf or NaN
        terms = [f"o{j}[{i}]" for j, n in outputs for i in range(n)]
        test.append(f"x = {' + '.join(terms)};")
        test.append("if (x - x != 0.0) {")
        test += [f"for (int i = 0; i < {n}; i++) if (!isfinite(o{j}[i])) "
                 f"return fail(a, NOT_FINITE, k, {j}, 0, recorded);" for j, n in outputs]
        test.append("}")
    for r, (_, width, b, off, f32) in enumerate(tuple(int(v) for v in e) for e in rec):
        ctype = "float" if f32 else "double"
        unpack.append(f"{ctype} *R{r} = ({ctype} *)(intptr_t)a->rec[{5 * r}];")
        cast = "(float)" if f32 else ""
        if width == 1:
            record.append(f"R{r}[row] = {cast}o{b}[{off}];")
        else:
            record.append(f"for (int i = 0; i < {width}; i++) "
                          f"R{r}[row * {width} + i] = {cast}o{b}[{off} + i];")
    recorded = "1" if every == 1 else "(k % every == 0 || k == n_steps)"
    return ("/* Generated by components/fmi/loop.py (shape_code) for one diagram's shape; "
            "see loop.c. */\n" + _macro("UNPACK", unpack) + _macro("OUTPUT_PASS", out) +
            _macro("CHECK", test) + f"#define RECORDED {recorded}\n" +
            _macro("RECORD", record) + _macro("STEP_PASS", step) +
            f"#define ALL_SENT ({all_sent})\n" + _macro("STEADY_OUTPUT_PASS", steady_out) +
            _macro("STEADY_STEP_PASS", steady_step))


def _library(code: str):
    """The loop compiled for the shape ``code`` (cached per shape), or None."""
    digest = hashlib.sha256(code.encode()).hexdigest()[:16]
    return compile_library(f"fmu_loop_{digest}", [HERE / "loop.c"],
                           generated={"fmu_loop_args.h": header([STEPS],
                                                                 "HYCOSIM_FMU_LOOP_ARGS_H"),
                                      "fmu_loop_shape.h": code},
                           entries=(STEPS.entry,))


def _address(fn) -> int | None:
    """The C address of a ctypes function (None for anything else: a Python wrapper)."""
    if not isinstance(fn, ctypes._CFuncPtr):  # type: ignore[attr-defined]
        return None
    return ctypes.cast(fn, ctypes.c_void_p).value


def _fmu_plan(block) -> dict | None:
    """What the loop needs of ``block`` (an FMI 2.0 co-simulation FMUBlock that is
    running): its function pointers, value references, buffers and port offsets; None
    when a port or a call is not one the loop serves."""
    # the block module registers this loop when imported: it is loaded whenever an
    # FMUBlock exists (looked up, not imported: block.py imports this module)
    FMUBlock = getattr(sys.modules.get(f"{__package__}.block"), "FMUBlock", None)
    if FMUBlock is None or not isinstance(block, FMUBlock) or block.fmi != 2 or \
            block._fmu is None or block._text_in or block._text_out or block._in_slow or \
            any(block._out_slow) or len(block._set_calls) > 1 or \
            any(len(c) > 1 for c in block._get_calls):
        return None
    if any(g.info.ctype is not ctypes.c_double for g in block._in_groups if g.n) or \
            any(g.info.ctype is not ctypes.c_double for gs in block._out_sets for g in gs
                if g.n):
        return None
    step = _address(block._do_step_raw)
    f = block._flip  # the output buffers the ports show now: the loop fills those
    sets, gets = block._set_calls, block._get_calls[f]
    plan: dict[str, Any] = {"block": block, "step": step, "flip": f,
            "set": _address(sets[0][0]) if sets else 0, "get": _address(gets[0][0])
            if gets else 0}
    if step is None or plan["set"] is None or plan["get"] is None:
        return None
    comp = sets[0][1][0].value if sets else gets[0][1][0].value if gets else \
        ctypes.c_void_p(block._fmu.component).value
    plan["comp"] = comp or 0
    if sets:
        _, (_, vr, n, buf), _ = sets[0]
        plan["in"] = (ctypes.addressof(vr), ctypes.addressof(buf), n.value)
    else:
        plan["in"] = (0, 0, 0)
    if gets:
        _, (_, vr, n, buf), _ = gets[0]
        plan["out"] = (ctypes.addressof(vr), ctypes.addressof(buf), n.value)
        base = ctypes.addressof(buf)
    else:
        plan["out"], base = (0, 0, 0), 0
    # each output port is a view of the buffer: its offset there, and its width
    plan["ports"] = {p: ((v.ctypes.data - base) // 8, v.size) for p, v in block._out_views[f]}
    if len(plan["ports"]) != len(block.outputs):
        return None
    plan["inputs"] = {p: i for p, _, i in block._in_scalars}
    if set(plan["inputs"]) != set(block.inputs):
        return None
    return plan


class FMULoop:
    """The tables of one run for ``k_fmu_steps``, its shape's code and the call (see
    the module): built in two steps, the tables and the code (``code``), then
    :meth:`bind` to the library compiled from them, which points the blocks' ports at
    the buffers the loop fills."""

    name = "fmu_loop"

    def __init__(self, run, plans: list[dict], wires: dict, rec: list):
        self.plans = plans
        m = run.master
        nb = len(plans)
        blk = np.zeros((nb, _WORDS), dtype=np.int64)
        in_at = np.zeros(nb + 1, dtype=np.int64)
        slots: list[tuple] = []  # (block, port, index in its buffer, source)
        for b, p in enumerate(plans):
            blk[b, :11] = [p["comp"], p["set"], p["get"], p["step"], *p["in"], *p["out"],
                           int(p["block"].feedthrough)]
            # the unconnected inputs first, then the wired ones (in the block's order)
            for port, idx in sorted(p["inputs"].items(),
                                    key=lambda pi, b=b: (b, pi[0]) in wires):  # type: ignore[misc]
                slots.append((b, port, idx, wires.get((b, port))))
            in_at[b + 1] = len(slots)
        n = max(1, len(slots))
        self.uval = np.zeros(n)
        wsrc = np.full((n, 4), -1, dtype=np.int64)
        wlin = np.zeros((n, 2))
        for i, (b, port, idx, src) in enumerate(slots):
            self.uval[i] = float(plans[b]["block"].u[port][0])
            wsrc[i, 3] = idx
            if src is not None:
                sb, off, lin = src
                wsrc[i, :3] = (sb, off, 0 if lin is None else 1)
                if lin is not None:
                    wlin[i] = lin
        self.slots = [(plans[b]["block"].u, port) for b, port, _, _ in slots]
        self.sent = np.array([int(p["block"]._sent) for p in plans], dtype=np.int64)
        # the wired inputs' own value references and buffer, per block: sent alone once
        # the block's inputs are (an unconnected input keeps what it was given)
        self._wired: list[tuple[np.ndarray, np.ndarray]] = []
        for b, (p, lo, hi) in enumerate(zip(plans, in_at[:-1], in_at[1:], strict=True)):
            n_in = p["in"][2]
            vr = np.ctypeslib.as_array((ctypes.c_uint32 * n_in).from_address(p["in"][0])) \
                if n_in else np.zeros(0, dtype=np.uint32)
            inbuf = (ctypes.c_double * n_in).from_address(p["in"][1]) if n_in else ()
            wired = [int(wsrc[i, 3]) for i in range(lo, hi) if wsrc[i, 0] >= 0]
            wvr = np.array(vr[wired], dtype=np.uint32) if wired else np.zeros(1, np.uint32)
            wbuf = np.zeros(max(1, len(wired)))
            self._wired.append((wvr, wbuf))
            blk[b, 11:] = (wvr.ctypes.data, wbuf.ctypes.data, len(wired))
            # the loop compares an unconnected input only until the block's inputs are
            # sent: one that differs from what the FMU has now makes them unsent, so the
            # first step sends it, as the block's _push_inputs would
            for i in range(lo, hi):
                if wsrc[i, 0] < 0 and inbuf[wsrc[i, 3]] != self.uval[i]:
                    self.sent[b] = 0
        recs = np.zeros((max(1, len(rec)), 5), dtype=np.int64)
        for r, (arr, b, off, width) in enumerate(rec):
            recs[r] = (arr.ctypes.data, width, b, off, int(arr.dtype == np.float32))
        self.info = np.zeros(7, dtype=np.int64)  # see loop.c (5, 6: live progress)
        self._arrays = [arr for arr, *_ in rec]  # kept alive: the loop writes them
        gs = m.scheme == "gauss-seidel"
        self.code = shape_code(blk, in_at, wsrc, recs[:len(rec)], gs=gs,
                               check=bool(m.check_outputs), every=m.record_every)
        self._values = dict(
            nb=nb, gs=int(gs), check=int(m.check_outputs), every=m.record_every,
            nrec=len(rec), step_first=0, k0=0, k1=0, n_steps=run.n_steps, row=0,
            t0=float(m.t0), h=float(m.step), blk=blk, sent=self.sent, in_at=in_at,
            uval=self.uval, wsrc=wsrc, wlin=wlin, rec=recs, info=self.info)

    def bind(self, lib) -> FMULoop:
        """The call of ``lib`` (compiled from :attr:`code`); the blocks' ports then show
        the buffers the loop fills."""
        for p in self.plans:
            blk_ = p["block"]
            blk_._flip = p["flip"]
            for port, view in blk_._out_views[p["flip"]]:
                blk_.y[port] = view
        self.call = STEPS.bind(lib, **self._values)
        return self

    def advance(self, run, k0: int, k1: int, step_first: bool, row: int) -> int:
        """Steps ``k0 .. k1`` in one call (see :func:`~automaton.master.register_loop`)."""
        args = self.call.args
        args.k0, args.k1, args.step_first, args.row = k0, k1, int(step_first), row
        code = self.call()
        self._write_back()
        recorded = int(self.info[4])
        if code == 0:
            return recorded
        _, k, b, status = (int(x) for x in self.info[:4])
        m = run.master
        t = m.t0 + k * m.step
        run.k, run.t = k, t
        run.n_rec += recorded
        in_step = code in (4, 5)  # after the step's sample: it is not in a partial trace
        run.before = run.n_rec - (1 if in_step and run.recorded(k) else 0)
        block = self.plans[b]["block"]
        passes = run.passes
        if code == 3:  # a non-finite output: the master's check names it
            passes.check.precise(t, k)
            raise AssertionError("the compiled loop found a non-finite output that the "
                                 "master's check did not")  # pragma: no cover
        passes.current = block
        if code == 5:
            block._step_refused(t, m.step, status)
            return recorded  # pragma: no cover - _step_refused raises
        try:
            block._bad_status(_CODES[code], status)
        except BaseException as exc:
            if code != 4 and passes.check is not None:
                passes.check.blame(t, k, block, exc)
            raise
        return recorded  # pragma: no cover - _bad_status raises

    def live(self) -> tuple[int, object]:
        """From another thread while a call runs (the hang watcher's snapshot): the
        samples recorded in it so far (each whole) and the block being called (None)."""
        n, b = int(self.info[5]), int(self.info[6])
        return n, self.plans[b]["block"] if 0 <= b < len(self.plans) else None

    def _write_back(self) -> None:
        """The blocks as the master's loop would leave them: their inputs' values and
        whether the FMU has them."""
        for (u, port), x in zip(self.slots, self.uval, strict=False):
            u[port] = np.array([x])
        for p, s in zip(self.plans, self.sent, strict=True):
            p["block"]._sent = bool(s)


def fmu_loop(run) -> FMULoop | None:
    """The compiled loop for ``run`` (a master's run after its initialisation), or None
    when the diagram is not one it serves (see the module) or the loop cannot be built."""
    from hycosim.automaton.master import _Transformed, _Watch

    # a LinearTransform exists only once its module is loaded (not imported here: it
    # imports the block module, which imports this one)
    LinearTransform = getattr(sys.modules.get(f"{__package__}.ssp"), "LinearTransform", None)

    m = run.master
    if m.scheme not in ("gauss-seidel", "jacobi") or m._located or m._automata or \
            m._watches or any(r != 1 for r in m._ratio.values()):
        return None
    blocks = run.passes.blocks
    if len(blocks) > _MAX_BLOCKS:
        return None
    plans = []
    for b in blocks:
        p = _fmu_plan(b)
        if p is None:
            return None
        plans.append(p)
    if len(run.passes.stepped) != len(blocks):
        return None
    index = {id(p["block"].y): i for i, p in enumerate(plans)}
    dst = {id(p["block"].u): i for i, p in enumerate(plans)}
    wires: dict[tuple[int, str], tuple] = {}
    for _, _, ws, _ in run.plan:
        for u, ip, y, op in ws:
            lin = None
            if isinstance(y, _Transformed):
                if LinearTransform is None or type(y.fn) is not LinearTransform:
                    return None
                lin, y = (float(y.fn.factor), float(y.fn.offset)), y.y
            if id(y) not in index or id(u) not in dst:
                return None
            sb = index[id(y)]
            off = plans[sb]["ports"].get(op)
            if off is None or off[1] != 1:
                return None
            wires[(dst[id(u)], ip)] = (sb, off[0], lin)
    rec = []
    for arr, y, p in run.rec:
        if isinstance(y, _Watch) or id(y) not in index or arr.dtype not in (
                np.float64, np.float32) or not arr.flags.c_contiguous:
            return None
        b = index[id(y)]
        off, width = plans[b]["ports"][p]
        if int(np.prod(arr.shape[1:])) != width:
            return None
        rec.append((arr, b, off, width))
    if len(rec) > _MAX_RECORDS or sum(len(p["inputs"]) for p in plans) > _MAX_SLOTS:
        return None
    loop = FMULoop(run, plans, wires, rec)
    lib = choose("auto", lambda: _library(loop.code), "fmu_loop")
    if lib is None:
        return None
    return loop.bind(lib)


register_loop(fmu_loop)
