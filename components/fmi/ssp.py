"""SSP (System Structure and Parameterization 1.0) import and export of systems of FMUs.

Import (:func:`read_ssp`) reads an
``.ssp`` archive (``SystemStructure.ssd`` at its root, the FMUs and ``.ssv``
files inside) or a bare ``.ssd`` file (sources relative to its folder) with the
standard library's XML parser and builds a :class:`~automaton.Diagram`:

- one :class:`~components.fmi.block.FMUBlock` per ``ssd:Component`` (co-simulation
  FMUs). Its input ports are the component's input connectors that are connected
  (or bound to a value, below); unconnected, unbound inputs keep the FMU's start
  values. Its output ports are its output connectors, or every output of the FMU
  when the component declares none. A port is named as its connector (a ``.`` in
  the name becomes ``_``: port names have no dots).
- one connection per ``ssd:Connection``. A ``ssc:LinearTransformation``
  (``factor``, ``offset``) or a unit conversion becomes an
  :class:`~automaton.blocks.Affine` block between the two ports, named
  ``A:x->B:y`` after the connection. Unit conversion: when both connectors give
  a unit (``ssc:Real unit=...``) and the units differ, the value is converted
  through the ``ssd:Units`` definitions (``SI = factor * v + offset``; the base
  unit exponents must agree) unless the connection says
  ``suppressUnitConversion="true"``. A linear transformation maps the source
  value, in the source's unit, to the target value in the target's unit, so it
  replaces the unit conversion rather than adding to it.
- parameter bindings (``ssd:ParameterBinding``, an ``.ssv`` file or inline
  ``ssd:ParameterValues``) of components (names are FMU variables, after the
  binding's ``prefix``) and of the system (names ``Component.variable``). A value
  bound to a declared input connector that is not connected becomes a fixed
  input (:meth:`~automaton.Diagram.set_input`); every other value is a start
  value of the FMU block (``parameters``).
- the ``ssd:DefaultExperiment`` (``startTime``, ``stopTime``) as
  :attr:`~automaton.Diagram.default_experiment`.

Everything else that would change the system's meaning is refused with one
:class:`~automaton.exceptions.ParameterError` that names the element: nested
systems, signal dictionaries, components that are not co-simulation FMUs,
connections to the system's own connectors, boolean/integer/enumeration mapping
transformations, parameter mappings, non-local sources, ``Binary`` values; and
malformed input (XML that does not parse, missing attributes, numbers that are
not numbers, unknown components or connectors, undefined units).

Export (:func:`write_ssp`) writes a
diagram made of FMU blocks whose ports each map one scalar variable named as the
port (the default ports of an FMI 2 FMU), and of size-1 Affine blocks on wires
between them (written as linear transformations; an imported diagram exports
again): the FMUs as
``resources/<block>.fmu``, one connector per port and parameter, one
``resources/<block>.ssv`` per block with parameters (fixed inputs included),
so that :func:`read_ssp` gives the same blocks, connections, parameters and
fixed inputs back.
"""

from __future__ import annotations

import math
import shutil
import tempfile
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from xml.etree import ElementTree as ET

import numpy as np

from automaton.blocks import Affine
from automaton.diagram import Diagram
from automaton.exceptions import HycosimError, ParameterError

from .block import FMUBlock, read_description
from .variables import is_signal

__all__ = ["NS", "read_ssp", "write_ssp"]

#: The SSP 1.0 namespaces.
NS = {"ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
      "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
      "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
      "ssm": "http://ssp-standard.org/SSP1/SystemStructureParameterMapping"}
_PREFIX = {v: k for k, v in NS.items()}
_FMU_TYPE = "application/x-fmu-sharedlibrary"
_SSV_TYPE = "application/x-ssp-parameter-set"
_EXPONENTS = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")
_REALS = {"Real", "Float64", "Float32"}
_INTS = {"Integer", "Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32", "Int64", "UInt64"}


def _tag(el: ET.Element) -> str:
    """``prefix:Local`` of an element (the URI when the namespace is not SSP)."""
    uri, _, local = el.tag[1:].partition("}") if el.tag.startswith("{") else ("", "", el.tag)
    return f"{_PREFIX.get(uri, uri)}:{local}" if uri else local


def _q(name: str) -> str:
    pre, local = name.split(":")
    return f"{{{NS[pre]}}}{local}"


def _what(el: ET.Element) -> str:
    """The element as a message names it: ``<ssd:Component name='B'>``."""
    keys = [k for k in ("name", "startElement", "startConnector", "endElement", "endConnector",
                        "source") if k in el.attrib]
    return "<" + " ".join([_tag(el)] + [f"{k}={el.attrib[k]!r}" for k in keys]) + ">"


def _bad(el: ET.Element, why: str) -> ParameterError:
    return ParameterError(f"SSP element {_what(el)}: {why}")


def _attr(el: ET.Element, key: str) -> str:
    if key not in el.attrib or not el.attrib[key].strip():
        raise _bad(el, f"the attribute {key!r} is missing.")
    return el.attrib[key]


def _num(el: ET.Element, key: str, default: float | None = None) -> float:
    if key not in el.attrib:
        if default is None:
            raise _bad(el, f"the attribute {key!r} is missing.")
        return default
    try:
        x = float(el.attrib[key])
    except ValueError:
        raise _bad(el, f"{key}={el.attrib[key]!r} is not a number.") from None
    if not math.isfinite(x):
        raise _bad(el, f"{key}={el.attrib[key]!r} is not finite.")
    return x


def _parse(path: Path, what: str) -> ET.Element:
    try:
        return ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise ParameterError(f"the {what} {path.name!r} is not well-formed XML: {exc}.") from None
    except OSError as exc:
        raise ParameterError(f"the {what} {str(path)!r} cannot be read: "
                             f"{exc.strerror or exc}.") from None


def _port(connector: str) -> str:
    return connector.replace(".", "_")


def _ports(c: _Component, connectors) -> dict[str, str]:
    """Port name -> connector; two connectors that would share a port name are an error."""
    out: dict[str, str] = {}
    for k in connectors:
        if out.setdefault(_port(k), k) != k:
            raise _bad(c.el, f"the connectors {out[_port(k)]!r} and {k!r} would both be the "
                             f"port {_port(k)!r} (port names have no dots).")
    return out


@dataclass
class _Component:
    el: ET.Element
    name: str
    source: Path
    connectors: dict[str, tuple[str, str | None]] = field(default_factory=dict)  # kind, unit
    values: dict[str, Any] = field(default_factory=dict)


def _source(el: ET.Element, root: Path, key: str = "source") -> Path:
    src = _attr(el, key)
    if "://" in src or src.startswith(("/", "file:")):
        raise _bad(el, f"only sources relative to the system description are supported; "
                       f"got {key}={src!r}.")
    p = (root / src).resolve()
    if root.resolve() not in p.parents:
        raise _bad(el, f"the source {src!r} points outside the system description's folder.")
    if not p.is_file():
        raise _bad(el, f"the source {src!r} is not in the SSP.")
    return p


def _units(root: ET.Element) -> dict[str, tuple[tuple[float, ...], float, float]]:
    out = {}
    units = root.find(_q("ssd:Units"))
    for u in ([] if units is None else list(units)):
        if _tag(u) != "ssc:Unit":
            raise _bad(u, "unexpected element in ssd:Units.")
        base = u.find(_q("ssc:BaseUnit"))
        if base is None:
            raise _bad(u, "the unit has no ssc:BaseUnit.")
        exps = tuple(_num(base, k, 0.0) for k in _EXPONENTS)
        factor = _num(base, "factor", 1.0)
        if factor == 0.0:
            raise _bad(base, "factor=0 is not a unit.")
        out[_attr(u, "name")] = (exps, factor, _num(base, "offset", 0.0))
    return out


def _value(p: ET.Element) -> Any:
    """The value of one ``ssv:Parameter``."""
    kids = list(p)
    kinds = [k for k in kids if _tag(k) != "ssc:Annotations"]
    if len(kinds) != 1:
        raise _bad(p, "a parameter must have exactly one value element (ssv:Real, ...).")
    v = kinds[0]
    kind = _tag(v).partition(":")[2]
    if kind in _REALS:
        return _num(v, "value")
    if kind == "String":  # an empty string is a value
        if "value" not in v.attrib:
            raise _bad(v, "the attribute 'value' is missing.")
        return v.attrib["value"]
    raw = _attr(v, "value")
    if kind in _INTS:
        try:
            return int(raw)
        except ValueError:
            raise _bad(v, f"value={raw!r} is not an integer.") from None
    if kind == "Boolean":
        if raw not in ("true", "false", "1", "0"):
            raise _bad(v, f"value={raw!r} is not a boolean (true, false).")
        return raw in ("true", "1")
    if kind == "Enumeration":
        return raw
    raise _bad(v, f"ssv:{kind} parameter values are not supported.")


def _parameter_set(binding: ET.Element, root: Path) -> dict[str, Any]:
    """Names and values of one ``ssd:ParameterBinding`` (its prefix applied)."""
    if binding.attrib.get("type", _SSV_TYPE) != _SSV_TYPE:
        raise _bad(binding, f"only {_SSV_TYPE} parameter sources are supported; got "
                            f"type={binding.attrib['type']!r}.")
    for k in binding:
        if _tag(k) == "ssd:ParameterMapping":
            raise _bad(k, "parameter mappings are not supported.")
    inline = binding.find(_q("ssd:ParameterValues"))
    if "source" in binding.attrib:
        if inline is not None:
            raise _bad(binding, "a binding has either a source or inline ParameterValues.")
        pset = _parse(_source(binding, root), "parameter set")
    elif inline is not None:
        found = inline.find(_q("ssv:ParameterSet"))
        if found is None:
            raise _bad(inline, "it holds no ssv:ParameterSet.")
        pset = found
    else:
        raise _bad(binding, "it has neither a source nor ParameterValues.")
    if _tag(pset) != "ssv:ParameterSet":
        raise _bad(pset, "the parameter source is not an ssv:ParameterSet.")
    prefix = binding.attrib.get("prefix", "")
    params = pset.find(_q("ssv:Parameters"))
    out: dict[str, Any] = {}
    for p in ([] if params is None else list(params)):
        if _tag(p) != "ssv:Parameter":
            raise _bad(p, "unexpected element in ssv:Parameters.")
        out[prefix + _attr(p, "name")] = _value(p)
    return out


def _bindings(el: ET.Element, root: Path) -> dict[str, Any]:
    out: dict[str, Any] = {}
    holder = el.find(_q("ssd:ParameterBindings"))
    for b in ([] if holder is None else list(holder)):
        if _tag(b) != "ssd:ParameterBinding":
            raise _bad(b, "unexpected element in ssd:ParameterBindings.")
        out.update(_parameter_set(b, root))  # later bindings override earlier ones
    return out


def _component(el: ET.Element, root: Path) -> _Component:
    tag = _tag(el)
    if tag == "ssd:System":
        raise _bad(el, "nested systems are not supported; flatten the system.")
    if tag == "ssd:SignalDictionaryReference":
        raise _bad(el, "signal dictionaries are not supported.")
    if tag != "ssd:Component":
        raise _bad(el, "unexpected element in ssd:Elements.")
    if el.attrib.get("type", _FMU_TYPE) != _FMU_TYPE:
        raise _bad(el, f"only FMU components ({_FMU_TYPE}) are supported; got "
                       f"type={el.attrib['type']!r}.")
    if el.attrib.get("implementation", "any") not in ("any", "CoSimulation"):
        raise _bad(el, f"only co-simulation is supported; got "
                       f"implementation={el.attrib['implementation']!r}.")
    name = _attr(el, "name")
    if "." in name:
        raise _bad(el, "component names with '.' are not supported (block names have no dots).")
    comp = _Component(el, name, _source(el, root))
    conns = el.find(_q("ssd:Connectors"))
    for c in ([] if conns is None else list(conns)):
        if _tag(c) != "ssd:Connector":
            raise _bad(c, "unexpected element in ssd:Connectors.")
        kind = _attr(c, "kind")
        if kind not in ("input", "output", "parameter", "calculatedParameter", "inout"):
            raise _bad(c, f"kind={kind!r} is not a connector kind.")
        if kind == "inout":
            raise _bad(c, "inout connectors are not supported.")
        unit = None
        for t in c:
            if _tag(t) == "ssc:Real":
                unit = t.attrib.get("unit")
        comp.connectors[_attr(c, "name")] = (kind, unit)
    comp.values = _bindings(el, root)
    return comp


def _conversion(el, src: _Component, sc: str, dst: _Component, dc: str,
                units) -> tuple[float, float] | None:
    """``(factor, offset)`` of the connection, or None for a plain wire."""
    for k in el:
        t = _tag(k)
        if t == "ssc:LinearTransformation":
            return _num(k, "factor", 1.0), _num(k, "offset", 0.0)
        if t.endswith("MappingTransformation"):
            raise _bad(k, "mapping transformations are not supported.")
        if t not in ("ssc:Annotations", "ssd:ConnectionGeometry"):
            raise _bad(k, "unexpected element in a connection.")
    if el.attrib.get("suppressUnitConversion", "false") in ("true", "1"):
        return None
    u1, u2 = src.connectors.get(sc, ("", None))[1], dst.connectors.get(dc, ("", None))[1]
    if u1 is None or u2 is None or u1 == u2:
        return None
    for u in (u1, u2):
        if u not in units:
            raise _bad(el, f"the unit {u!r} is not defined in ssd:Units.")
    (e1, f1, o1), (e2, f2, o2) = units[u1], units[u2]
    if e1 != e2:
        raise _bad(el, f"the units {u1!r} and {u2!r} have different dimensions.")
    # SI = f1 * v + o1 = f2 * w + o2
    return f1 / f2, (o1 - o2) / f2


def read_ssp(path: str | Path) -> Diagram:
    """Build a :class:`~automaton.Diagram` from an ``.ssp`` archive or an ``.ssd`` file.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    Diagram
        Its FMU blocks keep the archive's files in a temporary folder that lives
        as long as the diagram.

    Raises
    ------
    ParameterError
        For a missing file, and for every unsupported or malformed SSP element
        (the message names it).
    """
    path = Path(path)
    if not path.is_file():
        raise ParameterError(f"`path`: the SSP {str(path)!r} does not exist.")
    tmp = None
    if path.suffix.lower() == ".ssp":
        if not zipfile.is_zipfile(path):
            raise ParameterError(f"`path`: {str(path)!r} is not an SSP archive (not a zip).")
        tmp = tempfile.TemporaryDirectory(prefix="hycosim-ssp-")
        with zipfile.ZipFile(path) as z:
            if "SystemStructure.ssd" not in z.namelist():
                tmp.cleanup()
                raise ParameterError(f"`path`: the SSP {str(path)!r} has no "
                                     f"SystemStructure.ssd at its root.")
            for info in z.infolist():  # refuse names that would leave the folder
                target = (Path(tmp.name) / info.filename).resolve()
                if Path(tmp.name).resolve() not in target.parents:
                    tmp.cleanup()
                    raise ParameterError(f"`path`: the SSP {str(path)!r} holds a file outside "
                                         f"its root: {info.filename!r}.")
            z.extractall(tmp.name)
        root, ssd = Path(tmp.name), Path(tmp.name) / "SystemStructure.ssd"
    elif path.suffix.lower() == ".ssd":
        root, ssd = path.parent, path
    else:
        raise ParameterError(f"`path` must be an .ssp archive or an .ssd file; got "
                             f"{str(path)!r}.")
    try:
        d = _diagram(_parse(ssd, "system structure description"), root)
    except BaseException:
        if tmp is not None:
            tmp.cleanup()
        raise
    d._ssp_files = tmp  # type: ignore[attr-defined]  # removed with the diagram
    return d


def _diagram(top: ET.Element, root: Path) -> Diagram:
    if _tag(top) != "ssd:SystemStructureDescription":
        raise _bad(top, "the root element must be ssd:SystemStructureDescription.")
    systems = top.findall(_q("ssd:System"))
    if len(systems) != 1:
        raise _bad(top, f"it must hold exactly one ssd:System; got {len(systems)}.")
    system = systems[0]
    units = _units(top)
    comps: dict[str, _Component] = {}
    elements = system.find(_q("ssd:Elements"))
    for el in ([] if elements is None else list(elements)):
        c = _component(el, root)
        if c.name in comps:
            raise _bad(el, "a component of this name is already in the system.")
        comps[c.name] = c
    for name, value in _bindings(system, root).items():  # system level: Component.variable
        cname, dot, var = name.partition(".")
        if not dot or cname not in comps:
            raise _bad(system, f"the parameter {name!r} names no component "
                               f"(expected 'Component.variable'; components: {sorted(comps)}).")
        comps[cname].values.setdefault(var, value)  # the component's own binding wins
    wires = []
    connections = system.find(_q("ssd:Connections"))
    for el in ([] if connections is None else list(connections)):
        if _tag(el) != "ssd:Connection":
            raise _bad(el, "unexpected element in ssd:Connections.")
        if "startElement" not in el.attrib or "endElement" not in el.attrib:
            raise _bad(el, "connections to the system's own connectors are not supported.")
        ends = []
        for side in ("start", "end"):
            cname, conn = _attr(el, f"{side}Element"), _attr(el, f"{side}Connector")
            if cname not in comps:
                raise _bad(el, f"{side}Element {cname!r} is not a component of the system.")
            kind = comps[cname].connectors.get(conn, (None,))[0]
            want = "output" if side == "start" else "input"
            if kind not in (None, want) and not (side == "start" and kind in (
                    "parameter", "calculatedParameter")):
                raise _bad(el, f"{side}Connector {conn!r} is {kind!r}, not an {want}.")
            ends.append((cname, conn))
        (a, x), (b, y) = ends
        wires.append((el, a, x, b, y, _conversion(el, comps[a], x, comps[b], y, units)))
    d = Diagram()
    for c in comps.values():
        connected = list(dict.fromkeys(y for _, _, _, b, y, _ in wires if b == c.name))
        fixed = {k: v for k, v in c.values.items()
                 if c.connectors.get(k, ("",))[0] == "input" and k not in connected}
        outs = [k for k, (kind, _) in c.connectors.items() if kind == "output"]
        params = {k: v for k, v in c.values.items() if k not in fixed}
        try:
            if not outs:  # none declared: every output of the FMU
                outs = [v.name for v in read_description(c.source).modelVariables
                        if v.causality == "output" and is_signal(v)]
        except HycosimError as exc:
            raise _bad(c.el, str(exc)) from None
        outs += [x for _, a, x, _, _, _ in wires if a == c.name and x not in outs]
        ins, out_ports = _ports(c, [*connected, *sorted(fixed)]), _ports(c, outs)
        try:
            block = FMUBlock(c.name, c.source, inputs=ins, outputs=out_ports,
                             parameters=params)
        except HycosimError as exc:
            raise _bad(c.el, str(exc)) from None
        d.add(block)
        for k, v in fixed.items():
            try:
                d.set_input(f"{c.name}.{_port(k)}", v)
            except HycosimError as exc:
                raise _bad(c.el, f"the bound input {k!r}: {exc}") from None
    for el, a, x, b, y, conv in wires:
        try:
            if conv is None:
                d.connect(f"{a}.{_port(x)}", f"{b}.{_port(y)}")
            else:
                g = d.add(Affine(f"{a}:{_port(x)}->{b}:{_port(y)}", *conv))
                d.connect(f"{a}.{_port(x)}", f"{g.name}.in")
                d.connect(f"{g.name}.out", f"{b}.{_port(y)}")
        except HycosimError as exc:
            raise _bad(el, str(exc)) from None
    exp = top.find(_q("ssd:DefaultExperiment"))
    if exp is not None:
        start = _num(exp, "startTime", 0.0)
        stop = _num(exp, "stopTime") if "stopTime" in exp.attrib else None
        if stop is not None and stop <= start:
            raise _bad(exp, f"stopTime must be after startTime; got {start} and {stop}.")
        d.default_experiment = (start, stop)
    return d


# -- export ---------------------------------------------------------------------------------
_SSV_KIND = {"Real": "Real", "Float64": "Float64", "Float32": "Float32", "Integer": "Integer",
             "Boolean": "Boolean", "String": "String", "Enumeration": "Integer"}


def _ssv_value(kind: str, value) -> str:
    if kind == "Boolean":
        return "true" if value else "false"
    if kind in ("Real", "Float64", "Float32"):
        return repr(float(value))
    return str(int(value)) if kind != "String" else str(value)


def write_ssp(diagram: Diagram, path: str | Path, *,
              default_experiment: tuple[float, float | None] | None = None) -> Path:
    """Write ``diagram`` (FMU blocks only) as the ``.ssp`` archive ``path``; return it.

    Parameters
    ----------
    diagram : Diagram
        Every block an :class:`~components.fmi.block.FMUBlock` whose ports each map
        one scalar variable named as the port.
    path : str or Path
        The ``.ssp`` file (written under a temporary name, then renamed).
    default_experiment : (start, stop), optional
        Default: the diagram's :attr:`~automaton.Diagram.default_experiment`.

    Raises
    ------
    ParameterError
        For a block that is not an FMU block, a port that maps several variables
        or is not named as its variable, or a parameter SSP 1.0 cannot carry.
    """
    path = Path(path)
    if path.suffix.lower() != ".ssp":
        raise ParameterError(f"`path` must end in .ssp; got {str(path)!r}.")
    for name, b in diagram.blocks.items():
        if not isinstance(b, (FMUBlock, Affine)):
            raise ParameterError(f"`diagram`: block {name!r} is a {type(b).__name__}; only "
                                 f"FMU blocks (and Affine blocks on wires between them) can be "
                                 f"written to SSP.")
    wiring = _ssp_wires(diagram)
    for pre, uri in NS.items():
        ET.register_namespace(pre, uri)
    top = ET.Element(_q("ssd:SystemStructureDescription"), {"version": "1.0",
                                                              "name": path.stem})
    system = ET.SubElement(top, _q("ssd:System"), {"name": path.stem})
    elements = ET.SubElement(system, _q("ssd:Elements"))
    files: dict[str, bytes | Path] = {}
    for name, b in diagram.blocks.items():
        if not isinstance(b, FMUBlock):  # an Affine: a transformation on a connection
            continue
        comp = ET.SubElement(elements, _q("ssd:Component"),
                             {"name": name, "type": _FMU_TYPE,
                              "source": f"resources/{name}.fmu"})
        files[f"resources/{name}.fmu"] = b.path
        conns = ET.SubElement(comp, _q("ssd:Connectors"))
        values = {k: (b._vars[k], v) for k, v in b.parameters.items()}
        for kind, ports in (("input", b.inputs), ("output", b.outputs)):
            for port in ports:
                var = _scalar_port(b, kind, port)
                if kind == "input" and (name, port) in diagram.fixed_inputs:
                    values[var.name] = (var, diagram.fixed_inputs[(name, port)].tolist())
                ET.SubElement(conns, _q("ssd:Connector"), {"name": var.name, "kind": kind})
        for k in sorted(b.parameters):
            if b._vars[k].causality in ("parameter", "structuralParameter"):
                ET.SubElement(conns, _q("ssd:Connector"), {"name": k, "kind": "parameter"})
        if values:
            files[f"resources/{name}.ssv"] = _ssv(name, values)
            holder = ET.SubElement(comp, _q("ssd:ParameterBindings"))
            ET.SubElement(holder, _q("ssd:ParameterBinding"),
                          {"source": f"resources/{name}.ssv"})
    wires = ET.SubElement(system, _q("ssd:Connections"))
    for src, sp, dst, dp, conv in wiring:
        el = ET.SubElement(wires, _q("ssd:Connection"),
                           {"startElement": src, "startConnector": sp,
                            "endElement": dst, "endConnector": dp})
        if conv is not None:
            ET.SubElement(el, _q("ssc:LinearTransformation"),
                          {"factor": repr(conv[0]), "offset": repr(conv[1])})
    exp = default_experiment if default_experiment is not None else diagram.default_experiment
    if exp is not None:
        attrs = {"startTime": repr(float(exp[0]))}
        if exp[1] is not None:
            attrs["stopTime"] = repr(float(exp[1]))
        ET.SubElement(top, _q("ssd:DefaultExperiment"), attrs)
    files["SystemStructure.ssd"] = _xml(top)
    path.parent.mkdir(parents=True, exist_ok=True)
    part = path.with_name(path.name + ".part")
    with zipfile.ZipFile(part, "w", zipfile.ZIP_DEFLATED) as z:
        for arc, data in files.items():
            if isinstance(data, Path):
                z.write(data, arc)
            else:
                z.writestr(arc, data)
    shutil.move(part, path)
    return path


def _ssp_wires(diagram: Diagram) -> list[tuple]:
    """``(src, port, dst, port, (factor, offset) or None)`` between FMU blocks: a wire
    through an Affine block of size 1 (fed by an FMU block, feeding FMU blocks) is one
    connection with a linear transformation per FMU input it feeds."""
    blocks = diagram.blocks
    out: list[tuple[str, str, str, str, tuple[float, float] | None]] = []
    feeds = {c.dst: c for c in diagram.connections if isinstance(blocks[c.dst], Affine)}
    for c in diagram.connections:
        g = blocks[c.src]
        if isinstance(blocks[c.dst], Affine):
            continue
        if not isinstance(g, Affine):
            out.append((c.src, c.src_port, c.dst, c.dst_port, None))
            continue
        up = feeds.get(c.src)
        if g.inputs["in"] != 1 or up is None or isinstance(blocks[up.src], Affine):
            raise ParameterError(f"`diagram`: Affine block {g.name!r} must be of size 1 and "
                                 f"fed by an FMU block to be an SSP linear transformation.")
        out.append((up.src, up.src_port, c.dst, c.dst_port,
                    (float(g.factor[0]), float(g.offset[0]))))
    return out


def _scalar_port(b: FMUBlock, kind: str, port: str):
    names = b.port_variables[kind + "s"][port]
    if names != [port] or b.size_of(b._vars[port]) != 1:
        raise ParameterError(f"`diagram`: {kind} port {port!r} of block {b.name!r} maps "
                             f"{names}; an SSP connector is one scalar variable, so the port "
                             f"must map one, named as the port.")
    return b._vars[port]


def _ssv(name: str, values: Mapping[str, tuple[Any, Any]]) -> bytes:
    pset = ET.Element(_q("ssv:ParameterSet"), {"version": "1.0", "name": name})
    params = ET.SubElement(pset, _q("ssv:Parameters"))
    for k, (var, v) in sorted(values.items()):
        kind = _SSV_KIND.get(var.type)
        vals = list(v) if isinstance(v, (list, tuple, np.ndarray)) else [v]
        if kind is None or len(vals) != 1:
            raise ParameterError(f"`diagram`: parameter {k!r} of block {name!r} ({var.type}, "
                                 f"{len(vals)} value(s)) cannot be written to SSP 1.0.")
        p = ET.SubElement(params, _q("ssv:Parameter"), {"name": k})
        ET.SubElement(p, _q(f"ssv:{kind}"), {"value": _ssv_value(kind, vals[0])})
    return _xml(pset)


def _xml(el: ET.Element) -> bytes:
    ET.indent(el)
    return ET.tostring(el, encoding="utf-8", xml_declaration=True)
