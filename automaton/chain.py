"""A diagram's macro step as one native call (design decision D33).

Where blocks have compiled kernels, a :class:`~automaton.master.Master` runs its macro
steps through one C call each: the kernels' calls of every such block, in the diagram's
evaluation order, with the copies that wire them and the rows that record them
(``chain.c``). Python runs only where a block has no kernel (a source such as a
reference or a noise stream, evaluated first, or a block in the middle, which splits the
chain), at recording of what Python blocks produce, and at events: a call whose result
is not the expected one (a QP to solve, a jump to record, a non-finite value) stops the
chain, its handler runs in Python, and the chain goes on with the next call. The numpy
path stays the reference: a master without the chain gives the same trace to 1e-9.

A block takes part through :meth:`Block.native_plan <automaton.block.Block.native_plan>`,
asked once the first macro step has run (in Python, with every first-sample rule): a
:class:`Plan` for the next two macro steps (phase 0, then 1, in turn from there on),
built on the block's state at that moment. A plan names the buffers its kernels read
each input port from, the arrays its outputs are in at each phase, its calls for the
output pass and for the step pass at each phase, and ``sync(phase)``, which makes the
block's Python attributes those after a native step of that phase (before a handler
reads them and when the run ends). Blocks that double-buffer their outputs or states
(so that what a block read before a step stays as it was) are two calls, one per phase.

One macro call ``k`` (phase ``p``): the Python sources of step ``k`` (their outputs go
into per-phase staging arrays), then in one native call the step pass of step ``k - 1``
(phase ``1 - p``), the output pass of step ``k``, the output check and the recorded
row ``k`` (at the steps a thinned trace records; into a float32 trace, each value cast);
the run stops (asked to, or at its end) between two macro calls, so never
between a sample and the step after it.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Mapping, Sequence

import numpy as np

from .block import native_methods_intact
from .native import Call, Library, Signature, choose

if TYPE_CHECKING:
    from .block import Block

__all__ = ["CHAIN", "Copy", "NativeStep", "Op", "Plan", "PyCall", "copy_op", "finite_op",
           "watch_op"]

HERE = Path(__file__).resolve().parent

#: The runner and its two helpers (``chain.c``).
CHAIN = Library("chain", [HERE / "chain.c"], [
    Signature("k_chain", """int n; int start; const int64_t *fn; const int64_t *arg;
                            const int64_t *ok; const int64_t *tptr; double t; int64_t *code"""),
    Signature("k_copies", "int n; const int64_t *spec; const int64_t *row"),
    Signature("k_narrow", "int n; const int64_t *spec; const int64_t *row"),
    Signature("k_finite", "int n; const int64_t *ptr; const int64_t *count", lowest=-1),
    Signature("k_nonzero", "const int64_t *x"),
])


class Op:
    """One compiled call of a native step: the bound :class:`~automaton.native.Call`, the
    result that lets the step go on (``ok``), the name of the struct's ``double`` field
    that gets the step's time (``t_field``), and ``handler(result, t)``, run in Python
    for any other result before the step goes on (default: the call's own check, which
    raises :class:`~automaton.exceptions.KernelError` for a refusal)."""

    __slots__ = ("call", "ok", "t_field", "handler", "block", "keep")

    def __init__(self, call: Call, ok: int = 0, *, t_field: str | None = None,
                 handler: Callable[[int, float], None] | None = None, keep: Any = None):
        self.call, self.ok, self.t_field, self.handler = call, int(ok), t_field, handler
        self.block: Block | None = None  # set by the composer (it names a failing block)
        self.keep = keep  # what the struct points to, kept alive with it


class Plan:
    """A block's part in a native step for phases 0 and 1 (see the module docstring).

    Parameters
    ----------
    inputs : dict of str to list of arrays
        Per input port, the C-contiguous buffers its kernels read it from (the value is
        copied into each before the block's calls that read it).
    outputs : (dict, dict)
        Per phase, port -> the array the block's output is in after its output pass.
    output_ops, step_ops : (list of Op, list of Op)
        Per phase, the calls of its output pass and of its step pass.
    sync : callable, optional
        ``sync(phase)``: the block's Python state (its ``y``, its attributes) as after a
        native step of that phase.
    before : callable, optional
        ``before(t)``: Python the block needs before every macro step (rebinding a table
        that changes at given times); None for most blocks.
    """

    def __init__(self, inputs: Mapping[str, Sequence[np.ndarray]],
                 outputs: Sequence[Mapping[str, np.ndarray]], output_ops: Sequence[list],
                 step_ops: Sequence[list] = ([], []), *,
                 sync: Callable[[int], None] | None = None,
                 before: Callable[[float], None] | None = None):
        self.inputs, self.outputs = inputs, outputs
        self.output_ops, self.step_ops = output_ops, step_ops
        self.sync, self.before = sync, before


def library():
    """The chain runner's library, or None (no compiler, ``HYCOSIM_KERNEL=numpy``, or
    ``HYCOSIM_KERNEL_OFF=chain``)."""
    return choose("auto", CHAIN.load, "chain")


def _rows(a: np.ndarray) -> tuple[int, int, int]:
    """``(rows, bytes per row, row stride)`` of an array whose rows are contiguous (a
    C-contiguous array is one row), or ValueError."""
    if a.flags.c_contiguous:
        return 1, a.nbytes, a.nbytes
    if a.ndim == 2 and a.strides[1] == a.itemsize:
        return a.shape[0], a.shape[1] * a.itemsize, a.strides[0]
    raise ValueError(f"an array of shape {a.shape} and strides {a.strides} has no "
                     f"contiguous rows")


class Copy:
    """A copy of a native step: ``src`` into ``dst`` (a wire between two blocks' buffers),
    or, ``record``, into the recorded row of ``dst`` (a sample of the trace; a float32
    trace's from float64: ``narrow``, each value rounded as numpy's assignment rounds
    it). Consecutive copies of a kind become one op (``k_copies``, ``k_narrow``)."""

    __slots__ = ("spec", "keep", "narrow")

    def __init__(self, src: np.ndarray, dst: np.ndarray, record: bool = False):
        rows, width, ss = _rows(src)
        target = dst[0] if record else dst
        self.narrow = record and src.dtype == np.float64 and target.dtype == np.float32
        # (a sample is the value, not its bytes: an int output into a float trace, say,
        # is not copied here, and the run steps in Python, which converts it)
        if not target.flags.c_contiguous or \
                target.nbytes != rows * width // (2 if self.narrow else 1) or \
                target.dtype.itemsize != src.dtype.itemsize and not self.narrow or \
                record and not self.narrow and target.dtype != src.dtype:
            raise ValueError(f"cannot copy shape {src.shape} {src.dtype} into "
                             f"{target.shape} {target.dtype}")
        self.spec = (address(src), address(dst), rows, width, ss,
                     width // 2 if self.narrow else width, target.nbytes if record else 0)
        self.keep = (src, dst)


class PyCall:
    """A Python call among a block's ops (guards a block evaluates in Python before its
    compiled round, say): ``fn(t)``, with the block's inputs wired for Python first. It
    splits the native run it sits in."""

    __slots__ = ("fn", "block")

    def __init__(self, fn: Callable[[float], None]):
        self.fn, self.block = fn, None


def copy_op(src: np.ndarray, dst: np.ndarray) -> Copy:
    """The copy of ``src`` into ``dst`` (C-contiguous, as many bytes; ``src``'s rows
    contiguous) in a native step: a wire, or a block's own copy between its buffers."""
    return Copy(src, dst)


def _copies(lib, copies: list[Copy], row: np.ndarray) -> Op:
    """The op of ``copies`` (all of one kind: narrowing or not)."""
    spec = np.array([c.spec for c in copies], dtype=np.int64).reshape(len(copies), 7)
    entry = "k_narrow" if copies[0].narrow else "k_copies"
    call = CHAIN[entry].bind(lib, n=len(copies), spec=spec, row=row)
    return Op(call, keep=(spec, [c.keep for c in copies]))


def finite_op(lib, arrays: Sequence[np.ndarray], handler) -> Op:
    """The op that checks every double of ``arrays`` (each C-contiguous, or a view into
    a C-contiguous buffer, which is checked whole) is finite; ``handler`` runs where one
    is not."""
    bufs, seen = [], set()
    for a in arrays:
        if a.dtype != np.float64:
            continue
        b = a if a.flags.c_contiguous else a.base
        while b is not None and not b.flags.c_contiguous and b.base is not None:
            b = b.base
        if b is None or not b.flags.c_contiguous or b.dtype != np.float64:
            raise ValueError("an output without a contiguous buffer")
        if id(b) not in seen:
            seen.add(id(b))
            bufs.append(b)
    ptr = np.array([address(b) for b in bufs], dtype=np.int64)
    count = np.array([b.size for b in bufs], dtype=np.int64)
    call = CHAIN["k_finite"].bind(lib, n=len(bufs), ptr=ptr, count=count)
    return Op(call, ok=-1, handler=handler, keep=(bufs, ptr, count))


def watch_op(lib, counter: np.ndarray, handler) -> Op:
    """The op whose ``handler`` runs when ``counter[0]`` (int64) is not 0 (a kernel's count
    of what Python must hear of); the handler sets it back to 0."""
    call = CHAIN["k_nonzero"].bind(lib, x=counter)
    return Op(call, ok=0, handler=handler, keep=counter)


class _Segment:
    """A run of ops called by one runner call: their tables, by address."""

    def __init__(self, lib, ops: list[Op], step: set):
        self.ops = ops
        #: the ops of the step pass (their handlers get the step's start time)
        self.step = {o for o in ops if id(o) in step}
        self.fn = np.array([o.call.entry_address for o in ops], dtype=np.int64)
        self.arg = np.array([o.call.args_address for o in ops], dtype=np.int64)
        self.ok = np.array([o.ok for o in ops], dtype=np.int64)
        self.tptr = np.array([o.call.field_address(o.t_field) if o.t_field else 0
                              for o in ops], dtype=np.int64)
        self.code = np.zeros(1, dtype=np.int64)
        self.run = CHAIN["k_chain"].bind(lib, n=len(ops), start=0, fn=self.fn, arg=self.arg,
                                         ok=self.ok, tptr=self.tptr, t=0.0, code=self.code)
        self.start0 = 0  # the op a call of it begins at

    def starting(self, i: int) -> _Segment:
        """This segment entered at op ``i`` (the same tables and runner call)."""
        other = copy.copy(self)
        other.start0 = i
        return other


class NativeStep:
    """The macro steps of a run as native calls (see the module docstring); built by
    :meth:`build` once the first step has run, or not at all.

    ``macro(k, t)`` runs macro call ``k`` (``first``: without a step pass before it);
    ``finish()`` syncs every block's Python state with the last native step.
    """

    lib: Any
    master: Any
    passes: Any
    row: np.ndarray
    _py_check: Any
    _full_check: Any
    _checker: Callable
    _source: Callable

    def __init__(self):
        self.items: dict[tuple[int, bool, bool], list] = {}
        self.plans: dict[str, Plan] = {}
        #: the copy ops made, by their copies (kept alive by the ops' keep)
        self._copy_ops: dict[tuple[int, ...], Op] = {}
        self.phase = 0
        self.last: int | None = None  # the phase of the last native step (for finish)
        #: a handler of the step pass (of the step before) is running: if it raises, the
        #: run failed in that step
        self.failed_in_step = False

    # -- building ---------------------------------------------------------------------------
    @classmethod
    def build(cls, master, passes, rec, autos, row: np.ndarray, checker: Callable
              ) -> NativeStep | None:
        """The native steps of ``master``'s run (``passes``: its resolved passes; ``rec``,
        ``autos``: what it records; ``row``: the recorded row, int64 (1,); ``checker``:
        the master's output check, built on the blocks it checks), or None where
        they do not apply: no runner library, another scheme than Gauss-Seidel, loops,
        event location, watched variables, or no block with a
        plan (a block whose Python ``output`` or ``do_step`` was replaced after its class
        wrote its plan has none: :func:`~automaton.block.native_methods_intact`)."""
        lib = library()
        if lib is None or master.scheme != "gauss-seidel" or passes.loops or \
                master._located or master._watches:
            return None
        plans: dict[str, Plan] = {}
        for b, ratio, _, _ in passes.plan:
            # a block whose output or do_step was replaced after its plan was written (a
            # subclass, a patch) steps in Python: its plan would bypass the replacement
            fn = getattr(b, "native_plan", None) if native_methods_intact(b) else None
            plan = fn(master.step) if fn is not None and ratio == 1 else None
            if plan is not None:
                plans[b.name] = plan
        if not plans:
            return None
        self = cls()
        self.lib, self.plans, self.master, self.passes = lib, plans, master, passes
        self.row, self._checker = row, checker
        try:
            self._compose(rec, autos, row)
        except ValueError:  # an array the runner cannot address: the Python steps
            return None
        return self

    def _compose(self, rec, autos, row) -> None:
        master, passes, plans, lib = self.master, self.passes, self.plans, self.lib
        d = master.diagram
        native = set(plans)
        for name, plan in plans.items():
            for ops in plan.step_ops:
                if any(isinstance(o, Op) and o.t_field for o in ops):
                    raise ValueError("a step op that reads the time")  # (it would get t_k)
            for ops in (*plan.output_ops, *plan.step_ops):
                for o in ops:
                    if isinstance(o, (Op, PyCall)):
                        o.block = d.blocks[name]
                if any(isinstance(o, PyCall) for o in ops) and ops in plan.step_ops:
                    raise ValueError("a Python call in the step pass")
        ratio = master._ratio
        inputs_of: dict[str, list] = {}
        for c in d.connections:
            if c.transform is not None and (c.dst in native or c.src in native):
                raise ValueError("a transformed wire at a native block")
            inputs_of.setdefault(c.dst, []).append(c)
        for name, plan in plans.items():  # unconnected inputs: their fixed values, once
            b = d.blocks[name]
            wired = {c.dst_port for c in inputs_of.get(name, [])}
            for port, bufs in plan.inputs.items():
                if port not in wired and port in b.u:
                    for buf in bufs:
                        buf[...] = np.asarray(b.u[port], dtype=float).reshape(buf.shape)
        # the Python blocks that go first: those whose outputs read only such blocks'
        # (sources, blocks without feedthrough, and blocks fed by them alone); each of
        # their outputs is staged: copied, right after it is computed, into a stable array
        # per phase, so that the step pass of the step before (run after them) and the
        # native blocks read the values of their own step
        # Those without a step of their own go before the step pass of the step before
        # (their outputs do not depend on it), the others right after it.
        front: list[Block] = []
        stepping = {b.name for b, *_ in passes.stepped}
        for b, _, _, ft in passes.plan:
            if b.name not in native and (not ft or all(
                    c.src in {f.name for f in front} for c in inputs_of.get(b.name, []))):
                front.append(b)
        names_front = {b.name for b in front}
        after = [b for b in front if b.name in stepping]
        early = [b for b in front if b.name not in stepping]
        if any(c.src in {a.name for a in after} for b in early
               for c in inputs_of.get(b.name, [])):  # (an early block fed by a late one)
            early, after = [], front
        self.front = front
        self.before = [p.before for p in plans.values() if p.before is not None]
        stage: dict[tuple[str, str], tuple[np.ndarray, np.ndarray]] = {}

        def staged(src: str, port: str) -> tuple[np.ndarray, np.ndarray]:
            if (src, port) not in stage:
                v = np.asarray(d.blocks[src].y[port], dtype=float)
                stage[(src, port)] = (np.zeros(v.shape), np.zeros(v.shape))
            return stage[(src, port)]

        for b in front:
            for port in b.outputs:
                staged(b.name, port)
        py_native = {(c.src, c.src_port) for c in d.connections
                     if c.dst in native and c.src not in native}
        recorded = []  # (trace array, source block, port) of every recorded signal
        for arr, y, p in rec:
            owner = next(b for b in passes.blocks if b.y is y)
            recorded.append((arr, owner.name, p))
            if owner.name not in native:
                py_native.add((owner.name, p))
        for key in py_native:
            staged(*key)
        self.stage = stage

        def source(c, phase: int):
            """Where connection ``c``'s value is at ``phase``: an array (a native block's
            output, a staged one), or the source's output dict and port."""
            if c.src in native:
                return plans[c.src].outputs[phase][c.src_port]
            if (c.src, c.src_port) in stage:
                return stage[(c.src, c.src_port)][phase]
            return d.blocks[c.src].y, c.src_port

        self._source = source
        copies: dict[tuple[int, int, bool], Copy] = {}

        def copy_of(src: np.ndarray, dst: np.ndarray, record: bool = False) -> Copy:
            """The copy of ``src`` into ``dst``, one object per pair (phase 0's is in two
            lists: made, and bound into an op, once)."""
            key = (id(src), id(dst), record)
            if key not in copies:
                copies[key] = Copy(src, dst, record)
            return copies[key]

        def wires_into(name: str, phase: int) -> list[Copy]:
            out = []
            for c in inputs_of.get(name, []):
                for buf in plans[name].inputs.get(c.dst_port, []):
                    src = source(c, phase)
                    if not isinstance(src, np.ndarray):
                        raise ValueError("a native block fed by an unstaged output")
                    out.append(copy_of(src, buf))
            return out  # type: ignore[return-value]

        def py_item(kind: str, b, phase: int, ws) -> tuple:
            """A Python block's call at ``phase``: its wires (array or (dict, port)), and
            for an output the staging of its ports."""
            by_port = {c.dst_port: c for c in inputs_of.get(b.name, [])}
            wires = [(u, ip, source(by_port[ip], phase) if ip in by_port else (y, op))
                     for u, ip, y, op in ws]
            out = [(b.y, port, stage[(b.name, port)][phase])
                   for (src, port) in stage if src == b.name] if kind == "py" else []
            return (kind, b, wires, out, ratio[b.name])

        stepped = [(b, n, ws) for b, n, ws, _ in passes.stepped]
        out_wires = {b.name: ws for b, n, ws in passes.outputs}
        middle = [b for b, _, _, _ in passes.plan if b.name not in native
                  and b.name not in names_front]
        self._py_check = self._checker(middle) if middle and master.check_outputs else None
        self._full_check = passes.check
        for phase in (0, 1):
            heads = [py_item("py", b, phase, out_wires.get(b.name, ())) for b in early]
            post = [py_item("py", b, phase, out_wires.get(b.name, ())) for b in after]
            body: list = []  # the output pass after the Python sources
            for b, _, _, ft in passes.plan:
                if b.name in names_front:
                    continue
                if b.name in native:
                    if ft:
                        body += wires_into(b.name, phase)
                    body += plans[b.name].output_ops[phase]
                else:
                    body.append(py_item("py", b, phase, out_wires.get(b.name, ())))
            if self._py_check is not None:
                body.append(("check", None, [], [], 1))
            if master.check_outputs:
                arrays = [a for name in native for a in plans[name].outputs[phase].values()
                          if isinstance(a, np.ndarray)]
                arrays += [v[phase] for (src, _), v in stage.items() if src in names_front]
                body.append(finite_op(lib, arrays, self._check_failed))
            rows: list = []  # the recorded row's copies (left out at a step not recorded)
            for arr, name, port in recorded:
                src = plans[name].outputs[phase][port] if name in native else \
                    stage[(name, port)][phase]
                rows.append(copy_of(src, arr, record=True))
            for a, marr, jarr in autos:
                rows.append(copy_of(a.mode_index, marr, record=True))
                rows.append(copy_of(a.jump_count, jarr, record=True))
            # the step pass of the step before (the other phase)
            prev = 1 - phase
            steps: list = []
            for b, _, ws in stepped:
                if b.name in native:
                    if not b.feedthrough:
                        steps += wires_into(b.name, prev)
                    steps += plans[b.name].step_ops[prev]
                else:
                    steps.append(py_item("step", b, prev, ws))
            cut = (len(heads), len(heads) + len(steps))
            # a thinned trace (record_every > 1) also has each list without the row's
            # copies, for the steps it does not record (the rest of the call is the same)
            for record in (True, False) if master.record_every > 1 else (True,):
                full, first = self._segments(heads + steps + post + body +
                                             (rows if record else []), steps, cut)
                self.items[(phase, False, record)] = full
                if phase == 0:  # (the first native call is phase 0's, without a step pass)
                    self.items[(phase, True, record)] = first

    def _segments(self, items: list, step: list, cut: tuple[int, int]) -> tuple[list, list]:
        """``items`` with each run of ops (consecutive copies merged into one) as one runner
        segment (``step``: the ops of the step pass among them, items ``cut[0]`` to
        ``cut[1]``), and the same list without the step pass (the first native call's): its
        segments shared, the one the step pass ends in entered after it."""
        ids = {id(o) for o in step if isinstance(o, Op)}
        s0, s1 = cut
        out: list = []
        first: list = []
        run: list[Op] = []
        copies: list[Copy] = []
        lo: int | None = None  # the item the run in progress began at
        at_s1: int | None = None  # its ops before item s1, where s1 fell in it

        def flush_copies() -> None:
            while copies:  # an op per run of copies of one kind (narrowing or not)
                n = next((i for i, c in enumerate(copies) if c.narrow != copies[0].narrow),
                         len(copies))
                key = tuple(id(c) for c in copies[:n])
                if key not in self._copy_ops:  # (the same run of copies in two lists)
                    self._copy_ops[key] = _copies(self.lib, copies[:n], self.row)
                run.append(self._copy_ops[key])
                del copies[:n]

        def close() -> None:
            nonlocal run, lo, at_s1
            flush_copies()
            if run:
                seg = _Segment(self.lib, run, ids)
                out.append(seg)
                if at_s1 is not None:  # the step pass ends in it: from there on
                    if at_s1 < len(run):
                        first.append(seg.starting(at_s1))
                elif lo is None or not s0 <= lo < s1:
                    first.append(seg)
            run, lo, at_s1 = [], None, None

        for j, it in enumerate(items):
            if j == s0:
                close()  # (a segment begins with the step pass)
            if j == s1 and lo is not None:
                flush_copies()  # (no copy op across its end)
                at_s1 = len(run)
            if isinstance(it, (Copy, Op)):
                lo = j if lo is None else lo
                if isinstance(it, Copy):
                    copies.append(it)
                else:
                    flush_copies()
                    run.append(it)
                continue
            close()
            if isinstance(it, PyCall):
                it = ("call", it.block, [], it.fn, 1)
            out.append(it)
            if not s0 <= j < s1:
                first.append(it)
        close()
        return out, first

    # -- running ----------------------------------------------------------------------------
    def macro(self, k: int, t: float, t_prev: float, first: bool, record: bool = True
              ) -> None:
        """Macro call ``k`` at ``t`` (``t_prev``: the step before's time, of its step
        pass): phase ``k - k0`` mod 2 (``first``: the first one, which has no step pass
        of a native step before it; ``record``: step ``k``'s sample is recorded, into
        row ``self.row[0]``, which a thinned trace leaves out at the other steps)."""
        phase = self.phase
        for fn in self.before:
            fn(t)
        passes = self.passes
        for it in self.items[(phase, first, record)]:
            if isinstance(it, _Segment):
                run, n, i = it.run, len(it.ops), it.start0
                run.args.t = t
                while True:
                    run.args.start = i
                    i = run()
                    if i >= n:
                        break
                    op = it.ops[i]
                    passes.current = op.block
                    # a handler that raises in the step pass fails the step before
                    self.failed_in_step = op in it.step
                    self._handle(op, int(it.code[0]), t_prev if op in it.step else t, phase)
                    self.failed_in_step = False
                    passes.current = None
                    i += 1
                continue
            kind, b, wires, out, n = it
            if kind == "check":
                self._py_check(t, k)  # type: ignore[misc]
                continue
            if kind == "call":  # a block's Python among its ops: its inputs wired first
                passes.current = b
                self._wire_python(b, phase)
                out(t)
                passes.current = None
                continue
            # a sampled block between its samples: no call (its outputs hold; staged still)
            due = n == 1 or not (k if kind == "py" else k - 1) % n
            passes.current = b
            if due:
                for u, ip, src in wires:
                    u[ip] = src if isinstance(src, np.ndarray) else src[0][src[1]]
                if kind == "py":
                    b.output(t)
                else:
                    self.failed_in_step = True
                    b.do_step(t_prev, n * self.master.step)
                    self.failed_in_step = False
            for y, port, dst in out:
                dst[...] = y[port]
            passes.current = None
        self.last = phase
        self.phase = 1 - phase

    def _handle(self, op: Op, code: int, t: float, phase: int) -> None:
        """A call's unexpected result: its block's inputs wired for Python, its handler."""
        if op.block is not None and op.block.name in self.plans:
            self._wire_python(op.block, phase)
        if op.handler is None:
            op.call()  # raises KernelError for a refusal
            return
        op.handler(code, t)

    def _wire_python(self, b: Block, phase: int) -> None:
        """``b``'s input dict as the Python path would have it at ``phase``."""
        for c in self.master.diagram.connections:
            if c.dst == b.name:
                src = self._source(c, phase)
                b.u[c.dst_port] = src if isinstance(src, np.ndarray) else src[0][src[1]]

    def _check_failed(self, code: int, t: float) -> None:
        """A non-finite output somewhere: every block synced, the master's precise check
        names it (and raises); a non-finite entry outside every port goes on."""
        self.sync(self.phase)
        k = round((t - self.master.t0) / self.master.step)
        self._full_check.precise(t, k)

    def sync(self, phase: int) -> None:
        """Every block's Python state as after a native step of ``phase``."""
        for plan in self.plans.values():
            if plan.sync is not None:
                plan.sync(phase)
        for name in self.plans:
            self._wire_python(self.master.diagram.blocks[name], phase)

    def finish(self) -> None:
        """After the last native step: every block's Python state as the Python path
        leaves it."""
        if self.last is not None:
            self.sync(self.last)


def address(a: np.ndarray) -> int:
    """The address of an array's data (for a struct field declared as an address)."""
    return int(a.__array_interface__["data"][0])


def _selftest() -> None:
    """A fresh build of the runner: the copies (a strided column, strided rows narrow and
    wide, a recorded row, one into float32) and the finite check say what numpy says, and
    the runner stops at an unexpected result."""
    lib = CHAIN.load()  # (the build being tested)
    if lib is None:
        raise ValueError("no runner library to test")
    a = np.arange(12.0).reshape(4, 3)
    col, dst, trace = np.zeros(4), np.zeros((2, 2)), np.zeros((3, 4, 2))
    wide, wide_dst = np.arange(60.0).reshape(5, 12), np.zeros((5, 10))
    row = np.array([2], dtype=np.int64)
    op = _copies(lib, [Copy(a[:, :1], col), Copy(a[1:3, 1:], dst),
                       Copy(a[:, 1:], trace, True), Copy(wide[:, 1:11], wide_dst)], row)
    bad = np.array([1.0, np.inf])
    fin = finite_op(lib, [a, bad], None)
    seg = _Segment(lib, [op, fin], set())
    if seg.run() != 1 or seg.code[0] != 1:
        raise ValueError("the runner did not stop at the non-finite buffer")
    if not (np.array_equal(col, a[:, 0]) and np.array_equal(dst, a[1:3, 1:])
            and np.array_equal(trace[2], a[:, 1:]) and not trace[:2].any()
            and np.array_equal(wide_dst, wide[:, 1:11])):
        raise ValueError("the runner's copies differ from numpy's")
    # rounding to the nearest float (ties to even), overflow to inf, as numpy's cast
    x = np.array([[1 / 3, -2.0 ** -149 * 0.75, 1 + 2.0 ** -24, 1e39], [np.pi, -1e-50, 7.0,
                                                                      -3.4028235e38]])
    x32 = np.zeros((3, 2, 3), dtype=np.float32)
    narrow = Copy(x[:, 1:], x32, True)
    _copies(lib, [narrow], row).call()
    with np.errstate(over="ignore"):
        want = x[:, 1:].astype(np.float32)
    if not narrow.narrow or not np.array_equal(x32[2], want) or x32[:2].any():
        raise ValueError("the runner's float32 copies differ from numpy's")


CHAIN.selftests.append(_selftest)
