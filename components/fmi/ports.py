"""The ports of an FMU block: which FMU variables (or array elements) each port
maps, the block's direct feedthrough from the modelDescription, and the transfer
plan that moves the ports to and from the FMU in one Get/Set call per type.
"""

from __future__ import annotations

import ctypes
import re
from typing import TYPE_CHECKING, Any

import numpy as np
from fmpy.fmi1 import FMICallException
from hycosim.automaton.exceptions import ParameterError, did_you_mean

from .variables import Element, Group, convert_value, enum_values, is_signal, is_text, type_info

__all__ = ["FMUPorts"]

_ELEMENT = re.compile(r"^(.*)\[(\d+)\]$")

if TYPE_CHECKING:
    from collections.abc import Mapping
    from pathlib import Path

    from hycosim.automaton.block import PortSpec

    class _FMUHost:
        """For the type checker only (at run time the mixins' base is ``object``): what
        the FMU block (``components.fmi.block._FMUBase`` and :class:`~automaton.Block`)
        sets, and what each mixin calls of the other."""

        # the block's
        name: str
        inputs: dict[str, PortSpec]
        outputs: dict[str, PortSpec]
        u: dict[str, np.ndarray]
        y: dict[str, np.ndarray]
        path: Path
        md: Any  # fmpy's ModelDescription (fmpy ships no type information)
        fmi: int
        _interface: str
        _vars: dict[str, Any]
        parameters: dict[str, Any]
        logging: bool
        log: list[str]
        can_rollback: bool
        _fmu: Any
        _unzipped: str | None
        _condition: str
        _key: int
        _sent: bool
        event_mode: bool
        early_return: bool

        # FMUInstance's, called by FMUPorts and FMUEvents
        def _live(self): ...
        def _fail(self, why: str) -> None: ...
        def _terminated(self, t_end: float) -> None: ...
        def _call(self, function: str, fn, *args, **kwargs): ...
        def _set_values(self, values: Mapping[str, Any]) -> None: ...
        def get_value(self, name: str): ...
        def variables_reader(self, names: list[str]): ...

        # FMUPorts', called by FMUInstance
        def _var(self, param: str, name: str): ...
        def size_of(self, var) -> int: ...
        def _bind_transfer(self, fmu) -> None: ...
        def _pull_outputs(self) -> None: ...
        def _push_inputs(self) -> None: ...
else:
    _FMUHost = object


class FMUPorts(_FMUHost):
    """Mixin of the FMU blocks: variables, ports and their transfer. Expects
    ``path``, ``md``, ``fmi``, ``_vars``, ``parameters`` (set by the block) and
    ``_live``/``_call`` (:class:`~components.fmi.instance.FMUInstance`)."""

    # -- variables and ports ------------------------------------------------------------------
    def _var(self, param: str, name: str):
        if name not in self._vars:
            raise ParameterError(f"`{param}`: the FMU {self.path.name!r} has no variable "
                                 f"{name!r}{did_you_mean(name, self._vars)}.")
        return self._vars[name]

    def size_of(self, var) -> int:
        """Number of elements of ``var`` (structural parameters resolved)."""
        n = 1
        for d in getattr(var, "dimensions", None) or ():
            if d.start is not None:
                n *= int(d.start)
            else:
                dv = d.variable
                n *= int(self.parameters[dv.name][0]) if dv.name in self.parameters \
                    else int(dv.start)
        return n

    def _set_start(self, name: str, value) -> None:
        var = self._var("parameters", name)
        if var.causality not in ("parameter", "structuralParameter", "input") and \
                getattr(var, "initial", None) != "exact":
            raise ParameterError(f"`parameters`: {name!r} is {_a(var.causality)} "
                                 f"{var.causality} of the FMU without an exact start value; "
                                 f"only parameters, inputs and variables with initial='exact' "
                                 f"can be set.")
        if var.variability == "constant":
            raise ParameterError(f"`parameters`: {name!r} is a constant of the FMU.")
        self.parameters[name] = convert_value("parameters", var, self.fmi, value,
                                              self.size_of(var))

    def _elements(self, param: str, name: str, causalities) -> list[Element]:
        m = _ELEMENT.match(name)
        base, k = (m.group(1), int(m.group(2))) if m and m.group(1) in self._vars else (name, 0)
        var = self._var(param, base)
        ok = var.causality in causalities or (
            param == "inputs" and var.causality == "parameter" and var.variability == "tunable")
        if not ok:
            extra = " or a tunable parameter" if param == "inputs" else ""
            raise ParameterError(f"`{param}`: {base!r} is {_a(var.causality)} "
                                 f"{var.causality} ({var.variability}) of the FMU, not an "
                                 f"{causalities[0]}{extra}.")
        n = self.size_of(var)
        if not (is_signal(var) or is_text(var) and n == 1):
            what = "variables are not signals" if not is_text(var) else \
                "arrays are not ports (scalar ones are)"
            raise ParameterError(f"`{param}`: {base!r} is a {var.type} variable; {var.type} "
                                 f"{what}: use set_value()/get_value() or `parameters`.")
        if not k:
            return [Element(var, i, n) for i in range(n)]
        if not 1 <= k <= n:
            raise ParameterError(f"`{param}`: element {name!r} is out of range; {base!r} has "
                                 f"{n} element(s), addressed {base}[1] .. {base}[{n}].")
        return [Element(var, k - 1, n)]

    def _map_ports(self, param, mapping, causalities,
                   group: bool = False) -> dict[str, list[Element]]:
        if mapping is None:
            # clocked variables are exchanged at ticks only: ports of their own, with Event
            # Mode (components.fmi.events)
            out = {v.name: self._elements(param, v.name, causalities)
                   for v in self._vars.values() if v.causality in causalities and
                   (is_signal(v) or is_text(v) and self.size_of(v) == 1)
                   and not getattr(v, "clocks", None)}
            return _grouped(out) if group else out
        out = {}
        for port, names in mapping.items():
            names = [names] if isinstance(names, str) else list(names)
            out[port] = [e for n in names for e in self._elements(param, n, causalities)]
            if not out[port]:
                raise ParameterError(f"`{param}`: port {port!r} maps no variable.")
        return out

    def _feedthrough(self, ins, outs) -> bool:
        """True when a mapped output depends on a mapped input (ModelStructure), or
        when a tunable parameter is mapped as an input (dependencies never list
        parameters, yet an output may change with one)."""
        in_vars = {e.var.name for es in ins.values() for e in es}
        if not in_vars:
            return False
        if any(self._vars[n].causality == "parameter" for n in in_vars):
            return True
        if self.fmi == 1:  # FMI 1.0 co-simulation declares no output dependencies
            return True
        out_vars = {e.var.name for es in outs.values() for e in es}
        for u in self.md.outputs:
            if u.variable.name not in out_vars:
                continue
            if u.dependencies is None:  # no dependency list: depends on everything
                return True
            if in_vars & {d.name for d in u.dependencies}:
                return True
        return False

    def _initial_feedthrough(self, ins, outs) -> bool:
        """True when a mapped output depends on a mapped input in initialisation mode:
        it is an initial unknown (declared, or without an exact start where the
        modelDescription declares none) whose dependencies, when declared, name one."""
        in_vars = {e.var.name for es in ins.values() for e in es}
        out_vars = {e.var.name for es in outs.values() for e in es}
        if not in_vars or not out_vars:
            return False
        if self.fmi == 1:
            return True
        unknowns = list(getattr(self.md, "initialUnknowns", None) or [])
        if not unknowns:
            return any(getattr(self._vars[n], "initial", None) != "exact" for n in out_vars) \
                or self._feedthrough(ins, outs)
        for u in unknowns:
            if u.variable.name not in out_vars:
                continue
            if u.dependencies is None or in_vars & {d.name for d in u.dependencies}:
                return True
        return False

    def _plan(self, ports: dict[str, list[Element]], is_input: bool):
        """Transfer groups (one per Get/Set function) and, per port, its dtype and
        ``(group, positions in the group buffer, positions in the port)`` segments."""
        by_fn: dict[str, dict[str, tuple[Any, int]]] = {}
        for es in ports.values():
            for e in es:
                by_fn.setdefault(type_info(e.var.type, self.fmi).fn, {})[e.var.name] = (e.var,
                                                                                        e.size)
        groups = {fn: Group(type_info(next(iter(vs.values()))[0].type, self.fmi),
                            list(vs.values())) for fn, vs in by_fn.items()}
        for g in groups.values():
            if is_input:  # unmapped array elements keep their start values
                for v in g.vars:
                    n = self.size_of(v)
                    if v.name in self.parameters:
                        vals = self.parameters[v.name]
                    elif v.start is not None:
                        vals = [_parse(v.type, s) for s in str(v.start).split()]
                        vals = (vals * n)[:n] if len(vals) < n else vals[:n]
                    else:
                        continue
                    g.np[g.offset[v.name]:g.offset[v.name] + n] = vals
        plan = []
        for port, es in ports.items():
            types = {e.var.type for e in es}
            dtype = {"Int64": np.int64, "UInt64": np.uint64}.get(types.pop(), float) \
                if len(types) == 1 else float
            segs = []
            for fn, g in groups.items():
                ix = [(g.offset[e.var.name] + e.k, j) for j, e in enumerate(es)
                      if type_info(e.var.type, self.fmi).fn == fn]
                if not ix:
                    continue
                gpos = np.array([a for a, _ in ix])
                ppos = np.array([b for _, b in ix])
                checks = None
                if is_input:
                    checks = _checks([es[j] for j in ppos], self.fmi)
                segs.append((g, _as_slice(gpos), _as_slice(ppos), checks))
            plan.append((port, dtype, segs))
        return list(groups.values()), plan

    # -- port transfer ------------------------------------------------------------------------
    def _bind_transfer(self, fmu) -> None:
        """Prepare the per-step transfer for the instance ``fmu``: one call of the FMU's
        own ``fmi{1,2,3}{Get,Set}<Type>`` per type group with its arguments built once
        (fmpy's checking wrappers are skipped: the status is checked here), and the
        output ports as views into two buffers filled in turn, so a port's array stays
        valid until the block's next output but one (the Block protocol) and no array
        is allocated per step."""
        self._set_calls = self._calls(fmu, "Set", self._in_groups)
        self._get_calls = [self._calls(fmu, "Get", gs) for gs in self._out_sets]
        self._flip = 0
        self._sent = False  # the group buffers hold what the FMU has: nothing yet
        self._text_sent: dict[str, Any] = {}

    def _calls(self, fmu, verb: str, groups) -> tuple:
        out = []
        for g in groups:
            if g.n:
                name = f"fmi{self.fmi}{verb}{g.info.fn}"
                size = ctypes.c_size_t
                args = (ctypes.c_void_p(fmu.component), g.vr, size(len(g.vars)), g.buf) + \
                    ((size(g.n),) if self.fmi == 3 else ())
                out.append((_unchecked(fmu, name), args, name))
        return tuple(out)

    def _bad_status(self, function: str, status: int) -> None:
        """An FMI call of the transfer returned Discard, Error or Fatal: raise as the
        chokepoint does (the instance freed, the FMU's log in the error)."""
        self._call(function, _reraise, FMICallException(function, status))

    def _push_inputs(self) -> None:
        if self._fmu is None:
            self._live()
        u = self.u
        # The group buffers hold the values the FMU was last given: inputs that have not
        # changed since (an output pass after the step pass that set them, or a step after
        # the output pass) are not sent again, so each input crosses once per step.
        same = self._sent
        if self._text_in:
            if not same:
                self._text_sent.clear()
            for port, var in self._text_in:
                x = u[port][0]
                if self._text_sent.get(port, self) != x:
                    self._set_values({var.name: convert_value(port, var, self.fmi, x, 1)})
                    self._text_sent[port] = x
        for port, buf, i in self._in_scalars:
            x = u[port][0]
            if x != buf[i]:
                buf[i] = x
                same = False
        if self._in_slow:
            same = False
        for port, _, segs in self._in_slow:
            val = u[port]
            for g, gpos, ppos, checks in segs:
                x = val[ppos]
                if checks is not None:
                    _check_input(self.name, port, x, checks, ppos)
                g.np[gpos] = x
        if not same:
            for fn, args, name in self._set_calls:
                status = fn(*args)
                if status > 1:  # fmiOK and fmiWarning pass
                    self._bad_status(name, status)
            self._sent = True

    def _pull_outputs(self) -> None:
        if self._fmu is None:
            self._live()
        self._flip = k = 1 - self._flip
        for fn, args, name in self._get_calls[k]:
            status = fn(*args)
            if status > 1:
                self._bad_status(name, status)
        y = self.y
        for port, view in self._out_views[k]:
            y[port] = view
        for port, var in self._text_out:  # a fresh object array: str and bytes are immutable
            out = np.empty(1, dtype=object)
            out[0] = self.get_value(var.name)
            y[port] = out
        for port, dtype, segs in self._out_slow[k]:  # gathered: ports of several types
            out = np.empty(self.outputs[port], dtype=dtype)
            for g, gpos, ppos, _ in segs:
                out[ppos] = g.np[gpos]
            y[port] = out

    def _split_plans(self, ins, outs) -> None:
        """The transfer plans (see :meth:`_plan`) split into fast and general parts:
        real-valued scalar inputs are set element by element into the group buffer;
        an output port that is one contiguous run of one group buffer of its own dtype
        is a view of it; every other port is gathered or scattered by its segments."""
        self._text_in, self._text_out = [
            [(p, es[0].var) for p, es in ports.items() if is_text(es[0].var)]
            for ports in (ins, outs)]
        for kind, ports in (("inputs", ins), ("outputs", outs)):
            for p, es in ports.items():
                if len({is_text(e.var) for e in es}) > 1 or is_text(es[0].var) and len(es) > 1:
                    raise ParameterError(f"`{kind}`: port {p!r} mixes String/Binary variables "
                                         f"with others; a String or Binary port maps one.")
        ins = {p: es for p, es in ins.items() if not is_text(es[0].var)}
        outs = {p: es for p, es in outs.items() if not is_text(es[0].var)}
        self._in_groups, plan = self._plan(ins, is_input=True)
        self._in_scalars, self._in_slow = [], []
        for port, dtype, segs in plan:
            if len(segs) == 1 and segs[0][3] is None and self.inputs[port] == 1 and \
                    isinstance(segs[0][1], slice) and segs[0][0].buf._type_ is ctypes.c_double:
                self._in_scalars.append((port, segs[0][0].buf, segs[0][1].start))
            else:
                self._in_slow.append((port, dtype, segs))
        self._out_sets, self._out_views, self._out_slow = [], [], []
        for _ in range(2):
            groups, plan = self._plan(outs, is_input=False)
            views, slow = [], []
            for port, dtype, segs in plan:
                g, gpos, ppos, _ = segs[0] if len(segs) == 1 else (None, None, None, None)
                whole = isinstance(ppos, slice) and ppos == slice(0, self.outputs[port])
                if g is not None and isinstance(gpos, slice) and whole and \
                        g.np.dtype == np.dtype(dtype):
                    views.append((port, g.np[gpos]))
                else:
                    slow.append((port, dtype, segs))
            self._out_sets.append(groups)
            self._out_views.append(views)
            self._out_slow.append(slow)
        self._out_plan = plan


def _reraise(exc):
    """Raise ``exc`` inside the chokepoint (``self._call(name, _reraise, exc)``), which
    turns it into an FMUError with the FMU's log."""
    raise exc


def _unchecked(fmu, name: str):
    """The FMU's own ``name`` returning its status, called with ctypes arguments of
    the exact C types (built once in :meth:`FMUPorts._calls`): a function pointer of
    the library fmpy loaded without ctypes' per-call argument conversion (half the
    cost of a call); fmpy's wrapper, reporting the status, if that is not available."""
    # fmpy's function for ``name`` knows its C symbol (FMI 1.0: "<model>_fmiGetReal")
    symbol = getattr(getattr(fmu, "_functions", {}).get(name), "__name__", name)
    try:
        fn = fmu.dll._FuncPtr((symbol, fmu.dll))
    except (AttributeError, TypeError):
        return _status_of(getattr(fmu, name))
    fn.restype = ctypes.c_int
    return fn


def _status_of(wrapper):
    """fmpy's checking wrapper of an FMI function as a function returning the status
    (for an fmpy without the raw functions)."""
    def call(*args):
        try:
            wrapper(*args)
        except FMICallException as exc:
            return exc.status
        return 0
    return call


def _grouped(ports: dict[str, list[Element]]) -> dict[str, list[Element]]:
    """Scalar ports named ``a[1]`` .. ``a[n]`` (Modelica's flattened array elements,
    each index once from 1 to n) as one port ``a`` of size n, in index order;
    other ports as they are. The vector port takes the first element's place."""
    runs: dict[str, dict[int, str]] = {}
    for name in ports:
        m = _ELEMENT.match(name)
        if m and m.group(1) not in ports:
            runs.setdefault(m.group(1), {})[int(m.group(2))] = name
    whole = {base: [ix[k] for k in sorted(ix)] for base, ix in runs.items()
             if sorted(ix) == list(range(1, len(ix) + 1))}
    first = {names[0]: base for base, names in whole.items()}
    members = {n for names in whole.values() for n in names}
    out: dict[str, list[Element]] = {}
    for name, es in ports.items():
        if name in first:
            out[first[name]] = [e for n in whole[first[name]] for e in ports[n]]
        elif name not in members:
            out[name] = es
    return out


def _a(word: str) -> str:
    return "an" if word[:1].lower() in "aeiou" else "a"

def _parse(type_name: str, s: str):
    if type_name == "Boolean":
        return s.lower() in ("true", "1")
    if type_name in ("Real", "Float64", "Float32"):
        return float(s)
    return int(s)


def _as_slice(ix: np.ndarray):
    """A slice when the positions are contiguous (fast path), else the index array."""
    if len(ix) and np.array_equal(ix, np.arange(ix[0], ix[0] + len(ix))):
        return slice(int(ix[0]), int(ix[0]) + len(ix))
    return ix


def _checks(elements: list[Element], fmi: int):
    """Vectorised input checks of one segment, or None for real-valued elements."""
    infos = [type_info(e.var.type, fmi) for e in elements]
    if not any(i.integral for i in infos):
        return None
    lo = np.array([i.lo for i in infos])
    hi = np.array([i.hi_excl for i in infos])
    enums = [(j, enum_values(e.var)) for j, e in enumerate(elements) if e.var.type ==
             "Enumeration"]
    names = [f"{e.var.name}" + (f"[{e.k + 1}]" if e.size > 1 else "") + f" ({e.var.type})"
             for e in elements]
    return lo, hi, enums, names, [i.describe() for i in infos]


def _check_input(block: str, port: str, x, checks, ppos) -> None:
    lo, hi, enums, names, desc = checks
    if x.dtype.kind in "iu":
        bad = np.zeros(len(x), dtype=bool)
        # Integer inputs are exact; compare as Python ints only when near the 64-bit ends.
        xf = x.astype(float)
        near = np.abs(xf) >= 2.0 ** 52
        bad |= ~near & ((xf < lo) | (xf >= hi))
        for j in np.nonzero(near)[0]:
            bad[j] = not (int(lo[j]) <= int(x[j]) < int(hi[j]))
    else:
        bad = ~np.isfinite(x) | (x != np.floor(x)) | (x < lo) | (x >= hi)
    for j, allowed in enums:
        bad[j] |= (not bad[j]) and int(x[j]) not in allowed
    if bad.any():
        first = int(np.nonzero(bad)[0][0])
        allowed = dict(enums).get(first)
        at = ppos.start + first if isinstance(ppos, slice) else int(ppos[first])
        raise ParameterError(f"FMU block {block!r}: input port {port!r} element {at} goes "
                             f"to {names[first]} and got {x[first].item()!r}; expected "
                             + (f"one of {sorted(allowed)}" if allowed is not None
                                else desc[first])
                             + ".")
