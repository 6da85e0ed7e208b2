"""A compiled master loop for diagrams of FMI 2.0 co-simulation FMUs.

When every block of a run is an :class:`~components.fmi.block.FMUBlock` of FMI 2.0
whose ports are real scalars in (real runs out), wired plainly or through a
:class:`~components.fmi.ssp.LinearTransform`, under Gauss-Seidel or Jacobi at one
rate, with no hybrid automaton, no event location and no recorded variable other than
outputs, the master hands its macro steps to ``k_fmu_steps`` (``loop.c``): the wiring,
the inputs sent when they changed (``fmi2SetReal``), ``fmi2GetReal``, ``fmi2DoStep``,
the output check and the recording, in the master's own order, thousands of steps per
call (:func:`hycosim.automaton.master.register_loop`). The FMUs are called through the
same function pointers the blocks use, with the same values, so the trace is the same
(``tests/components/fmi/test_fmu_fast_path.py`` compares them); a bad status, a
non-finite output or a termination comes back to Python, which raises what the
master's own loop raises. Any other diagram runs the master's loop.

``HYCOSIM_KERNEL_OFF=fmu_loop`` (or ``HYCOSIM_KERNEL=numpy``) switches it off; without
a C compiler the master's loop runs. ``trace.meta["compiled_loop"]`` says when it ran.
The cost: ``studies/benchmarks/fmu_loop.py`` against a C loop of the same FMUs.
"""

from __future__ import annotations

import ctypes
import sys
from pathlib import Path
from typing import Any

import numpy as np
from hycosim.automaton.master import register_loop
from hycosim.automaton.native import Library, Signature, choose

__all__ = ["LIBRARY", "STEPS", "FMULoop", "fmu_loop"]

HERE = Path(__file__).resolve().parent

#: ``k_fmu_steps``'s arguments (see ``loop.c`` for the tables' layout).
STEPS = Signature(
    "k_fmu_steps",
    "int nb; int gs; int check; int every; int nrec; int step_first; int64_t k0; "
    "int64_t k1; int64_t n_steps; int64_t row; double t0; double h; const int64_t *blk; "
    "int64_t *sent; const int64_t *in_at; double *uval; const int64_t *wsrc; "
    "const double *wlin; const int64_t *rec; int64_t *info")
#: The compiled FMU loop.
LIBRARY = Library("fmu_loop", [HERE / "loop.c"], [STEPS])

_CODES = {1: "fmi2SetReal", 2: "fmi2GetReal", 4: "fmi2SetReal"}
_MAX_BLOCKS, _MAX_RECORDS, _MAX_SLOTS = 64, 512, 1024  # loop.c limits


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
    """The tables of one run for ``k_fmu_steps`` and the call (see the module)."""

    name = "fmu_loop"

    def __init__(self, run, lib, plans: list[dict], wires: dict, rec: list):
        self.plans = plans
        m = run.master
        nb = len(plans)
        blk = np.zeros((nb, 11), dtype=np.int64)
        in_at = np.zeros(nb + 1, dtype=np.int64)
        slots: list[tuple] = []  # (block, port, source block, offset, linear, a, b, index)
        for b, p in enumerate(plans):
            blk[b] = [p["comp"], p["set"], p["get"], p["step"], *p["in"], *p["out"],
                      int(p["block"].feedthrough)]
            # the unconnected inputs first: once the block's inputs are sent, the loop
            # skips them until a wired one changes (see push in loop.c)
            for port, idx in sorted(p["inputs"].items(),
                                    key=lambda pi, b=b: (b, pi[0]) in wires):  # type: ignore[misc]
                src = wires.get((b, port))
                slots.append((b, port, idx, src))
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
        # the loop compares a held (unconnected) input only until the block's inputs are
        # sent: one that differs from what the FMU has now makes them unsent, so the
        # first step sends it, as the block's _push_inputs would
        for b, (p, lo, hi) in enumerate(zip(plans, in_at[:-1], in_at[1:], strict=True)):
            inbuf = (ctypes.c_double * max(1, p["in"][2])).from_address(p["in"][1]) \
                if p["in"][2] else ()
            for i in range(lo, hi):
                if wsrc[i, 0] < 0 and inbuf[wsrc[i, 3]] != self.uval[i]:
                    self.sent[b] = 0
        recs = np.zeros((max(1, len(rec)), 5), dtype=np.int64)
        for r, (arr, b, off, width) in enumerate(rec):
            recs[r] = (arr.ctypes.data, width, b, off, int(arr.dtype == np.float32))
        self.info = np.zeros(7, dtype=np.int64)  # see loop.c (5, 6: live progress)
        self._arrays = [arr for arr, *_ in rec]  # kept alive: the loop writes them
        for p in plans:  # the ports show the buffers the loop fills
            blk_ = p["block"]
            blk_._flip = p["flip"]
            for port, view in blk_._out_views[p["flip"]]:
                blk_.y[port] = view
        self.call = STEPS.bind(
            lib, nb=nb, gs=int(m.scheme == "gauss-seidel"), check=int(m.check_outputs),
            every=m.record_every, nrec=len(rec), step_first=0, k0=0, k1=0,
            n_steps=run.n_steps, row=0, t0=float(m.t0), h=float(m.step), blk=blk,
            sent=self.sent, in_at=in_at, uval=self.uval, wsrc=wsrc, wlin=wlin, rec=recs,
            info=self.info)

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
    lib = choose("auto", LIBRARY.load, "fmu_loop")
    if lib is None:
        return None
    return FMULoop(run, lib, plans, wires, rec)


register_loop(fmu_loop)
