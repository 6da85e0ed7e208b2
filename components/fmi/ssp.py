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
- a table component (``type="application/table"``, as OMSimulator writes a CSV
  time table, or any component whose source is a ``.csv`` file): an
  :class:`~automaton.blocks.Table` read by its header's names
  (:meth:`~automaton.blocks.Table.from_csv`), one output connector per column it
  shows (every column when it declares none); its interpolation (``linear``,
  ``hold``) and extrapolation (``hold``, ``periodic``, ``error``) from an
  ``ssc:Annotation type="org.hycosim.table"`` holding a ``Table`` element with
  those attributes (default linear, hold).

Everything else that would change the system's meaning is refused with one
:class:`~automaton.exceptions.ParameterError` that names the element: nested
systems, signal dictionaries, components that are not co-simulation FMUs,
connections to the system's own connectors, boolean/integer/enumeration mapping
transformations, parameter mappings, non-local sources, ``Binary`` values; and
malformed input (XML that does not parse, missing attributes, numbers that are
not numbers, unknown components or connectors, undefined units).

Export (:func:`write_ssp`) writes a
diagram made of FMU blocks whose ports each map one scalar variable named as the
port (the default ports of an FMI 2 FMU), of size-1 Affine blocks on wires
between them (written as linear transformations; an imported diagram exports
again), and of tables with named columns (each a table component of its own,
``resources/<block>.csv``, connected by its column ports): the FMUs as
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
from hycosim.automaton.blocks import Affine, Table
from hycosim.automaton.diagram import Diagram
from hycosim.automaton.exceptions import HycosimError, ParameterError, did_you_mean

from .block import FMUBlock, read_description
from .instance import check_entries
from .me import FMUModelExchangeBlock
from .variables import is_signal

__all__ = ["NS", "STEP_NAMES", "LinearTransform", "SSPInfo", "ValueMapping", "read_ssp",
           "write_ssp"]

#: The SSP 1.0 namespaces.
NS = {"ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
      "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
      "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
      "ssm": "http://ssp-standard.org/SSP1/SystemStructureParameterMapping"}
_PREFIX = {v: k for k, v in NS.items()}
_FMU_TYPE = "application/x-fmu-sharedlibrary"
_TABLE_TYPE = "application/table"
_TABLE_ANNOTATION = "org.hycosim.table"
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


@dataclass(frozen=True)
class LinearTransform:
    """``factor * v + offset`` on a connection: an SSP linear transformation or a
    unit conversion (see :meth:`automaton.Diagram.connect`, ``transform``)."""

    factor: float
    offset: float = 0.0

    def __call__(self, v):
        if v.shape == (1,):  # a scalar connector (every SSP 1.0 one): no numpy arithmetic
            out = np.empty(1)
            out[0] = v.item() * self.factor + self.offset
            return out
        return v * self.factor + self.offset


class ValueMapping:
    """An SSP integer, boolean or enumeration mapping on a connection: each source
    value of ``table`` becomes its target value; other values pass unchanged (as
    the standard says)."""

    def __init__(self, table: Mapping[float, float]):
        self.table = {float(k): float(v) for k, v in table.items()}
        self._src = np.array(list(self.table), dtype=float)
        self._dst = np.array(list(self.table.values()), dtype=float)

    def __call__(self, v):
        v = np.asarray(v, dtype=float)
        hit = v[..., None] == self._src
        return np.where(hit.any(axis=-1), (hit * self._dst).sum(axis=-1), v)

    def __repr__(self) -> str:
        return f"ValueMapping({self.table!r})"

    def __eq__(self, other) -> bool:
        return isinstance(other, ValueMapping) and other.table == self.table

    def __hash__(self) -> int:
        return hash(tuple(self.table.items()))


class _Chain:
    """Transforms applied in turn (a path through nested systems' connectors)."""

    def __init__(self, fns):
        self.fns = list(fns)

    def __call__(self, v):
        for f in self.fns:
            v = f(v)
        return v

    def __repr__(self) -> str:
        return " then ".join(map(repr, self.fns))


def _compose(fns):
    """One transform for ``fns`` applied in turn (None for none); linear ones merge."""
    out: list = []
    for f in fns:
        if f is None:
            continue
        if out and isinstance(out[-1], LinearTransform) and isinstance(f, LinearTransform):
            g = out.pop()
            f = LinearTransform(f.factor * g.factor, f.factor * g.offset + f.offset)
        out.append(f)
    return None if not out else out[0] if len(out) == 1 else _Chain(out)


@dataclass
class _Component:
    el: ET.Element
    name: str        #: the block's name: the path through nested systems joined by '/'
    source: Path
    implementation: str
    connectors: dict[str, tuple[str, str | None]] = field(default_factory=dict)  # kind, unit
    values: dict[str, Any] = field(default_factory=dict)


@dataclass
class _Wire:
    el: ET.Element
    start: tuple[str, str]   #: (owner, connector): a component's name or a system's path
    end: tuple[str, str]
    transform: Any


@dataclass
class _Reader:
    """One SSD being read: where relative sources resolve, and whether they must
    stay inside an archive."""

    base: Path
    archive: Path | None
    units: dict = field(default_factory=dict)
    comps: dict[str, _Component] = field(default_factory=dict)
    systems: dict[str, dict[str, tuple[str, str | None]]] = field(default_factory=dict)
    wires: list[_Wire] = field(default_factory=list)

    def source(self, el: ET.Element, key: str = "source") -> Path:
        src = _attr(el, key)
        if "://" in src or src.startswith(("/", "file:", "\\")) or Path(src).is_absolute():
            raise _bad(el, f"only sources relative to the system description are supported; "
                           f"got {key}={src!r}.")
        p = (self.base / src).resolve()
        if self.archive is not None and self.base.resolve() not in p.parents:
            raise _bad(el, f"the source {src!r} points outside the SSP archive "
                           f"{self.archive.name!r}; the sources of an archive must be inside "
                           f"it (an .ssd file on disk may use '../').")
        if not p.is_file():
            where = f"the SSP {self.archive.name!r}" if self.archive is not None else \
                f"{str(self.base)!r}"
            raise _bad(el, f"the source {src!r} is not in {where}.")
        return p


def _join(path: str, name: str) -> str:
    return f"{path}/{name}" if path else name


def _mapping(m: ET.Element, reader: _Reader) -> dict[str, tuple[str, Any]]:
    """An ``ssm:ParameterMapping`` (inline or by ``source``): source name ->
    (target name, transform or None)."""
    if "source" in m.attrib:
        root = _parse(reader.source(m), "parameter mapping")
    else:
        found = m.find(_q("ssm:ParameterMapping"))
        if found is None:
            raise _bad(m, "it has neither a source nor an inline ssm:ParameterMapping.")
        root = found
    if _tag(root) != "ssm:ParameterMapping":
        raise _bad(root, "the mapping source is not an ssm:ParameterMapping.")
    out: dict[str, tuple[str, Any]] = {}
    for e in root:
        if _tag(e) == "ssc:Annotations":
            continue
        if _tag(e) != "ssm:MappingEntry":
            raise _bad(e, "unexpected element in ssm:ParameterMapping.")
        out[_attr(e, "source")] = (_attr(e, "target"), _transformation(e))
    return out


def _parameter_set(binding: ET.Element, reader: _Reader) -> dict[str, Any]:
    """Names and values of one ``ssd:ParameterBinding``: its parameter mapping
    applied (mapped names renamed and transformed, others applied by name), then
    its prefix."""
    if binding.attrib.get("type", _SSV_TYPE) != _SSV_TYPE:
        raise _bad(binding, f"only {_SSV_TYPE} parameter sources are supported; got "
                            f"type={binding.attrib['type']!r}.")
    mapping: dict[str, tuple[str, Any]] = {}
    for k in binding:
        if _tag(k) == "ssd:ParameterMapping":
            mapping.update(_mapping(k, reader))
    inline = binding.find(_q("ssd:ParameterValues"))
    if "source" in binding.attrib:
        if inline is not None:
            raise _bad(binding, "a binding has either a source or inline ParameterValues.")
        pset = _parse(reader.source(binding), "parameter set")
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
        name, value = _attr(p, "name"), _value(p)
        if name in mapping:
            name, fn = mapping[name]
            if fn is not None:
                if isinstance(value, (str, bytes)):
                    raise _bad(p, f"a transformation cannot map the {type(value).__name__} "
                                  f"value {value!r}.")
                value = fn(np.array([float(value)]))[0].item()
        out[prefix + name] = value
    return out


def _bindings(el: ET.Element, reader: _Reader) -> dict[str, Any]:
    out: dict[str, Any] = {}
    holder = el.find(_q("ssd:ParameterBindings"))
    for b in ([] if holder is None else list(holder)):
        if _tag(b) != "ssd:ParameterBinding":
            raise _bad(b, "unexpected element in ssd:ParameterBindings.")
        out.update(_parameter_set(b, reader))  # later bindings override earlier ones
    return out


def _connectors(el: ET.Element) -> dict[str, tuple[str, str | None]]:
    out: dict[str, tuple[str, str | None]] = {}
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
            if _tag(t) in ("ssc:Real", "ssc:Float64", "ssc:Float32"):
                unit = t.attrib.get("unit")
        out[_attr(c, "name")] = (kind, unit)
    return out


def _is_table(el: ET.Element) -> bool:
    return el.attrib.get("type") == _TABLE_TYPE or (
        "type" not in el.attrib and el.attrib.get("source", "").lower().endswith(".csv"))


def _table_options(el: ET.Element) -> dict[str, str]:
    """``kind`` and ``extrapolation`` of a table component from its hycosim annotation."""
    out = {"kind": "linear", "extrapolation": "hold"}
    holder = el.find(_q("ssd:Annotations"))
    for ann in ([] if holder is None else holder.findall(_q("ssc:Annotation"))):
        if ann.attrib.get("type") != _TABLE_ANNOTATION:
            continue
        for e in ann.iter():
            if e.tag.rpartition("}")[2] == "Table":
                out["kind"] = e.attrib.get("interpolation", out["kind"])
                out["extrapolation"] = e.attrib.get("extrapolation", out["extrapolation"])
    return out


def _component(el: ET.Element, reader: _Reader, path: str) -> _Component:
    if el.attrib.get("type", _FMU_TYPE) not in (_FMU_TYPE, _TABLE_TYPE) and not _is_table(el):
        raise _bad(el, f"only FMU components ({_FMU_TYPE}) and CSV tables ({_TABLE_TYPE}) are "
                       f"supported; got type={el.attrib['type']!r}.")
    impl = el.attrib.get("implementation", "any")
    if impl not in ("any", "CoSimulation", "ModelExchange"):
        raise _bad(el, f"implementation={impl!r} is not supported (any, CoSimulation, "
                       f"ModelExchange).")
    name = _attr(el, "name")
    if "." in name or "/" in name:
        raise _bad(el, "component names with '.' or '/' are not supported (a block's name "
                       "ends at the first dot; '/' joins nested systems).")
    comp = _Component(el, _join(path, name), reader.source(el), impl, _connectors(el))
    comp.values = _bindings(el, reader)
    return comp


#: Systems nested deeper than this are refused (they are read recursively; a real SSP
#: nests a few levels).
MAX_SYSTEM_DEPTH = 100


def _system(system: ET.Element, reader: _Reader, path: str, depth: int = 0) -> None:
    """Read one ``ssd:System`` (nested ones recursively, at most
    :data:`MAX_SYSTEM_DEPTH` deep) into ``reader``: components named by their path, the
    wires between connectors of components and systems, and the bindings, the enclosing
    system's over the inner ones (SSP 1.0)."""
    if depth > MAX_SYSTEM_DEPTH:
        raise _bad(system, f"systems nested more than MAX_SYSTEM_DEPTH = {MAX_SYSTEM_DEPTH} "
                           f"levels deep are not supported.")
    reader.systems[path] = _connectors(system)
    local: dict[str, str] = {}  # element name -> component name or system path
    elements = system.find(_q("ssd:Elements"))
    for el in ([] if elements is None else list(elements)):
        tag = _tag(el)
        if tag == "ssd:System":
            sub = _join(path, _attr(el, "name"))
            if "." in _attr(el, "name") or "/" in _attr(el, "name"):
                raise _bad(el, "system names with '.' or '/' are not supported.")
            _system(el, reader, sub, depth + 1)
            key = sub
        elif tag == "ssd:Component":
            c = _component(el, reader, path)
            key = c.name
            reader.comps[key] = c
        elif tag == "ssd:SignalDictionaryReference":
            raise _bad(el, "signal dictionaries are not supported.")
        else:
            raise _bad(el, "unexpected element in ssd:Elements.")
        if _attr(el, "name") in local:
            raise _bad(el, "an element of this name is already in the system.")
        local[_attr(el, "name")] = key
    for name, value in _bindings(system, reader).items():  # 'Element.variable', nested too
        target = _bound(name, path, reader)
        if target is None:
            raise _bad(system, f"the parameter {name!r} names no component (expected "
                               f"'Component.variable'; components: "
                               f"{sorted(n for n in local)}).")
        comp, var = target
        comp.values[var] = value  # the enclosing system's binding wins
    connections = system.find(_q("ssd:Connections"))
    for el in ([] if connections is None else list(connections)):
        if _tag(el) != "ssd:Connection":
            raise _bad(el, "unexpected element in ssd:Connections.")
        ends = []
        for side in ("start", "end"):
            conn = _attr(el, f"{side}Connector")
            if f"{side}Element" in el.attrib:
                ename = _attr(el, f"{side}Element")
                if ename not in local:
                    raise _bad(el, f"{side}Element {ename!r} is not an element of the system"
                                   f"{did_you_mean(ename, local)}.")
                ends.append((local[ename], conn))
            else:  # the system's own connector
                if conn not in reader.systems[path]:
                    raise _bad(el, f"{side}Connector {conn!r} is not a connector of the "
                                   f"system {path or '(top)'!r}.")
                ends.append((path, conn))
        reader.wires.append(_Wire(el, ends[0], ends[1], None))


def _bound(name: str, path: str, reader: _Reader):
    """``(component, variable)`` that a system-level parameter ``name`` of the system
    at ``path`` binds: the longest element path that prefixes it ('Sub.A.x' is
    variable 'x' of component 'A' of the subsystem 'Sub')."""
    best = None
    for cname, c in reader.comps.items():
        if path and not cname.startswith(path + "/"):
            continue
        rel = cname[len(path) + 1:] if path else cname
        dotted = rel.replace("/", ".") + "."
        if name.startswith(dotted) and len(name) > len(dotted) and \
                (best is None or len(dotted) > best[0]):
            best = (len(dotted), c, name[len(dotted):])
    return None if best is None else best[1:]


def _kind_unit(node: tuple[str, str], reader: _Reader) -> tuple[str | None, str | None]:
    owner, conn = node
    table = reader.comps[owner].connectors if owner in reader.comps else \
        reader.systems.get(owner, {})
    return table.get(conn, (None, None))


def _transformation(el: ET.Element):
    """The transformation inside a connection or mapping entry, or None."""
    for k in el:
        t = _tag(k)
        if t == "ssc:LinearTransformation":
            return LinearTransform(_num(k, "factor", 1.0), _num(k, "offset", 0.0))
        if t in ("ssc:IntegerMappingTransformation", "ssc:BooleanMappingTransformation"):
            table = {}
            for e in k:
                if _tag(e) != "ssc:MapEntry":
                    continue
                vals = []
                for key in ("source", "target"):
                    raw = _attr(e, key)
                    if t.startswith("ssc:Boolean"):
                        if raw not in ("true", "false", "1", "0"):
                            raise _bad(e, f"{key}={raw!r} is not a boolean.")
                        vals.append(1.0 if raw in ("true", "1") else 0.0)
                    else:
                        vals.append(_num(e, key))
                table[vals[0]] = vals[1]
            return ValueMapping(table)
        if t == "ssc:EnumerationMappingTransformation":
            raise _bad(k, "enumeration mapping transformations are not supported (map the "
                          "item values with an ssc:IntegerMappingTransformation).")
        if t not in ("ssc:Annotations", "ssd:ConnectionGeometry"):
            raise _bad(k, "unexpected element in a connection.")
    return None


def _conversion(w: _Wire, reader: _Reader):
    """The transform of one wire: its transformation, else the unit conversion
    between its two connectors' units (None for a plain wire)."""
    given = _transformation(w.el)
    if given is not None:
        return given
    if w.el.attrib.get("suppressUnitConversion", "false") in ("true", "1"):
        return None
    u1, u2 = _kind_unit(w.start, reader)[1], _kind_unit(w.end, reader)[1]
    if u1 is None or u2 is None or u1 == u2:
        return None
    for u in (u1, u2):
        if u not in reader.units:
            raise _bad(w.el, f"the unit {u!r} is not defined in ssd:Units.")
    (e1, f1, o1), (e2, f2, o2) = reader.units[u1], reader.units[u2]
    if e1 != e2:
        raise _bad(w.el, f"the units {u1!r} and {u2!r} have different dimensions.")
    # SI = f1 * v + o1 = f2 * w + o2
    return LinearTransform(f1 / f2, (o1 - o2) / f2)


def _routes(reader: _Reader) -> list[tuple[ET.Element, str, str, str, str, Any]]:
    """Every wire into a component's input, followed back through the connectors of
    (nested) systems to a component's output: ``(el, src, port, dst, port, transform)``
    with the transforms along the path composed."""
    into: dict[tuple[str, str], _Wire] = {}
    for w in reader.wires:
        w.transform = _conversion(w, reader)
        if w.end in into:
            raise _bad(w.el, f"the connector {w.end[1]!r} of {w.end[0] or '(top)'!r} is "
                             f"already connected.")
        into[w.end] = w
    out = []
    for end, w in into.items():
        if end[0] not in reader.comps:
            continue
        kind = _kind_unit(end, reader)[0]
        if kind not in (None, "input", "parameter"):
            raise _bad(w.el, f"endConnector {end[1]!r} is {kind!r}, not an input.")
        path = [w]
        while path[-1].start[0] not in reader.comps:
            up = into.get(path[-1].start)
            if up is None:
                owner, conn = path[-1].start
                raise _bad(path[-1].el, f"the connector {conn!r} of the system "
                                        f"{owner or '(top)'!r} is fed by nothing; "
                                        f"the top system's own inputs are not supported.")
            if len(path) > len(reader.wires):
                raise _bad(w.el, "the connection goes round in a loop of system connectors.")
            path.append(up)
        src = path[-1].start
        kind = _kind_unit(src, reader)[0]
        if kind not in (None, "output", "parameter", "calculatedParameter"):
            raise _bad(path[-1].el, f"startConnector {src[1]!r} is {kind!r}, not an output.")
        out.append((w.el, src[0], src[1], end[0], end[1],
                    _compose([p.transform for p in reversed(path)])))
    return out


def _step_annotation(top: ET.Element) -> tuple[float, str] | None:
    """A fixed macro step given by a tool annotation: an attribute (or element) named
    one of :data:`STEP_NAMES` inside an ``ssc:Annotation`` of the default experiment,
    else of the system description or its system (e.g. OMSimulator's
    ``oms:FixedStepMaster stepSize``); ``(step, where)``."""
    places = [top.find(_q("ssd:DefaultExperiment")), top, top.find(_q("ssd:System"))]
    for place in places:
        holder = None if place is None else place.find(_q("ssd:Annotations"))
        for ann in ([] if holder is None else holder.findall(_q("ssc:Annotation"))):
            for e in ann.iter():
                local = e.tag.rpartition("}")[2]
                found = [(k, v) for k, v in e.attrib.items() if k in STEP_NAMES]
                if local in STEP_NAMES and (e.text or "").strip():
                    found.append((local, e.text.strip()))  # type: ignore[union-attr]
                for key, raw in found:
                    try:
                        h = float(raw)
                    except ValueError:
                        raise _bad(e, f"{key}={raw!r} is not a number.") from None
                    if not (math.isfinite(h) and h > 0):
                        raise _bad(e, f"{key}={raw!r} is not a positive step.")
                    return h, f"{key} in the annotation {ann.attrib.get('type', '?')!r}"
    return None


#: Names a tool annotation gives a fixed macro step under (see :func:`read_ssp`).
STEP_NAMES = ("stepSize", "fixedStepSize", "baseStepSize", "macroStepSize",
              "communicationStepSize")


@dataclass
class SSPInfo:
    """What :func:`read_ssp` read besides the diagram (``diagram.ssp``)."""

    ssd: str                         #: the system description's file name
    step: float | None = None        #: the fixed macro step a tool annotation gave
    step_source: str | None = None   #: where it was given


def read_ssp(path: str | Path, *, ssd: str | None = None,
             start_values: Mapping[str, Any] | None = None) -> Diagram:
    """Build a :class:`~automaton.Diagram` from an ``.ssp`` archive or an ``.ssd`` file.

    Parameters
    ----------
    path : str or Path
    ssd : str, optional
        For an archive: the system description to read (``"Variant.ssd"`` or
        ``"Variant"``); default ``SystemStructure.ssd``.
    start_values : mapping of 'Component.variable' -> value, optional
        Start values over every binding (``"A.body.m": 2.0``; a nested component
        is ``"Sub/A.x"``).

    Returns
    -------
    Diagram
        Its FMU blocks keep the archive's files in a temporary folder that lives
        as long as the diagram; ``diagram.ssp`` is an :class:`SSPInfo` and
        ``diagram.default_experiment`` the system's start and stop time.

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
        name = "SystemStructure.ssd" if ssd is None else \
            ssd if ssd.lower().endswith(".ssd") else ssd + ".ssd"
        try:
            with zipfile.ZipFile(path) as z:
                infos = z.infolist()
        except (zipfile.BadZipFile, OSError, ValueError) as exc:
            raise ParameterError(f"`path`: the SSP {str(path)!r} is not a readable zip "
                                 f"archive: {exc}") from None
        for info in infos:  # refuse names that would leave the folder
            if info.filename.startswith(("/", "\\")) or ".." in info.filename.replace(
                    "\\", "/").split("/") or info.filename[1:2] == ":":
                raise ParameterError(f"`path`: the SSP {str(path)!r} holds a file outside "
                                     f"its root: {info.filename!r}.")
        # an FMU's limits (size, ratio, entries, one entry of a name) before anything is
        # unpacked: a later SystemStructure.ssd would silently replace the first
        check_entries(infos, f"`path`: the SSP {str(path)!r}", ParameterError)
        tmp = tempfile.TemporaryDirectory(prefix="hycosim-ssp-")
        with zipfile.ZipFile(path) as z:
            names = z.namelist()
            if name not in names:
                tmp.cleanup()
                have = sorted(n for n in names if n.lower().endswith(".ssd") and "/" not in n)
                raise ParameterError(f"`ssd`: the SSP {str(path)!r} has no {name} at its root"
                                     f"{did_you_mean(name, have)}; it holds "
                                     f"{', '.join(have) or 'no .ssd'}.")
            for info in z.infolist():  # refuse names that would leave the folder
                target = (Path(tmp.name) / info.filename).resolve()
                if Path(tmp.name).resolve() not in target.parents:
                    tmp.cleanup()
                    raise ParameterError(f"`path`: the SSP {str(path)!r} holds a file outside "
                                         f"its root: {info.filename!r}.")
            z.extractall(tmp.name)
        reader = _Reader(Path(tmp.name), path)
        file = Path(tmp.name) / name
    elif path.suffix.lower() == ".ssd":
        if ssd is not None:
            raise ParameterError(f"`ssd` chooses a system description inside an .ssp "
                                 f"archive; {str(path)!r} is one already.")
        reader, file = _Reader(path.parent, None), path
    else:
        raise ParameterError(f"`path` must be an .ssp archive or an .ssd file; got "
                             f"{str(path)!r}.")
    try:
        d = _diagram(_parse(file, "system structure description"), reader,
                     dict(start_values or {}))
    except BaseException:
        if tmp is not None:
            tmp.cleanup()
        raise
    d.ssp.ssd = file.name  # type: ignore[attr-defined]
    d._ssp_files = tmp  # type: ignore[attr-defined]  # removed with the diagram
    return d


def _diagram(top: ET.Element, reader: _Reader, start_values: dict[str, Any]) -> Diagram:
    if _tag(top) != "ssd:SystemStructureDescription":
        raise _bad(top, "the root element must be ssd:SystemStructureDescription.")
    systems = top.findall(_q("ssd:System"))
    if len(systems) != 1:
        raise _bad(top, f"it must hold exactly one ssd:System; got {len(systems)}.")
    reader.units = _units(top)
    _system(systems[0], reader, "")
    comps = reader.comps
    for key, value in start_values.items():
        cname, dot, var = key.partition(".")
        if not dot or not var or cname not in comps:
            raise ParameterError(f"`start_values`: {key!r} names no component variable "
                                 f"(expected 'Component.variable'"
                                 f"{did_you_mean(cname, comps)}; components: {sorted(comps)}).")
        comps[cname].values[var] = value
    wires = _routes(reader)
    d = Diagram()
    for c in comps.values():
        if _is_table(c.el):
            d.add(_table(c))
            continue
        connected = list(dict.fromkeys(y for _, _, _, b, y, _ in wires if b == c.name))
        fixed = {k: v for k, v in c.values.items()
                 if c.connectors.get(k, ("",))[0] == "input" and k not in connected}
        outs = [k for k, (kind, _) in c.connectors.items() if kind == "output"]
        params = {k: v for k, v in c.values.items() if k not in fixed}
        try:
            md = read_description(c.source, "any")
            me = c.implementation == "ModelExchange" or (
                c.implementation == "any" and md.coSimulation is None)
            if not outs:  # none declared: every output of the FMU
                outs = [v.name for v in md.modelVariables
                        if v.causality == "output" and is_signal(v)]
            outs += [x for _, a, x, _, _, _ in wires if a == c.name and x not in outs]
            ins = {k: k for k in [*connected, *sorted(fixed)]}
            cls = FMUModelExchangeBlock if me else FMUBlock
            block = cls(c.name, c.source, inputs=ins, outputs={k: k for k in outs},
                        parameters=params)
        except HycosimError as exc:
            raise _bad(c.el, str(exc)) from None
        d.add(block)
        for k, v in fixed.items():
            try:
                d.set_input(f"{c.name}.{k}", v)
            except HycosimError as exc:
                raise _bad(c.el, f"the bound input {k!r}: {exc}") from None
    for el, a, x, b, y, fn in wires:
        try:
            d.connect(f"{a}.{x}", f"{b}.{y}", transform=fn)
        except HycosimError as exc:
            raise _bad(el, str(exc)) from None
    d.ssp = SSPInfo("", *(_step_annotation(top) or (None, None)))  # type: ignore[attr-defined]
    exp = top.find(_q("ssd:DefaultExperiment"))
    if exp is not None:
        start = _num(exp, "startTime", 0.0)
        stop = _num(exp, "stopTime") if "stopTime" in exp.attrib else None
        if stop is not None and stop <= start:
            raise _bad(exp, f"stopTime must be after startTime; got {start} and {stop}.")
        d.default_experiment = (start, stop)
    return d


def _table(c: _Component) -> Table:
    """The :class:`Table` of a table component: its declared output connectors (or every
    column) by name, its options from the annotation."""
    if c.values:
        raise _bad(c.el, f"a table component takes no parameter bindings; got "
                         f"{sorted(c.values)}.")
    bad = [k for k, (kind, _) in c.connectors.items() if kind != "output"]
    if bad:
        raise _bad(c.el, f"a table component has output connectors only; got {bad}.")
    outs = list(c.connectors) or None
    try:
        return Table.from_csv(c.name, c.source, outs, **_table_options(c.el))
    except HycosimError as exc:
        raise _bad(c.el, str(exc)) from None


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
        if not isinstance(b, (FMUBlock, Affine, Table)):
            raise ParameterError(f"`diagram`: block {name!r} is a {type(b).__name__}; only "
                                 f"FMU blocks, tables and Affine blocks on wires between them "
                                 f"can be written to SSP.")
        if isinstance(b, Table) and b.names is None:
            raise ParameterError(f"`diagram`: table {name!r} has no column names; an SSP "
                                 f"table component connects its columns by name (give "
                                 f"`names`).")
    wiring = _ssp_wires(diagram)
    for pre, uri in NS.items():
        ET.register_namespace(pre, uri)
    top = ET.Element(_q("ssd:SystemStructureDescription"), {"version": "1.0",
                                                              "name": path.stem})
    system = ET.SubElement(top, _q("ssd:System"), {"name": path.stem})
    elements = ET.SubElement(system, _q("ssd:Elements"))
    files: dict[str, bytes | Path] = {}
    for name, b in diagram.blocks.items():
        if isinstance(b, Table):
            files[f"resources/{name}.csv"] = b.csv_text().encode()
            comp = ET.SubElement(elements, _q("ssd:Component"),
                                 {"name": name, "type": _TABLE_TYPE,
                                  "source": f"resources/{name}.csv"})
            conns = ET.SubElement(comp, _q("ssd:Connectors"))
            for col in b.names or ():
                ET.SubElement(conns, _q("ssd:Connector"), {"name": col, "kind": "output"})
            anns = ET.SubElement(comp, _q("ssd:Annotations"))
            ann = ET.SubElement(anns, _q("ssc:Annotation"), {"type": _TABLE_ANNOTATION})
            ET.SubElement(ann, "Table", {"interpolation": b.kind,
                                         "extrapolation": b.extrapolation})
            continue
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
        if isinstance(conv, LinearTransform):
            ET.SubElement(el, _q("ssc:LinearTransformation"),
                          {"factor": repr(conv.factor), "offset": repr(conv.offset)})
        elif isinstance(conv, ValueMapping):
            m = ET.SubElement(el, _q("ssc:IntegerMappingTransformation"))
            for s, t in conv.table.items():
                ET.SubElement(m, _q("ssc:MapEntry"), {"source": str(int(s)),
                                                      "target": str(int(t))})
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
    """``(src, port, dst, port, transform or None)`` between FMU blocks: a wire
    through an Affine block of size 1 (fed by an FMU block, feeding FMU blocks) is one
    connection with a linear transformation per FMU input it feeds."""
    blocks = diagram.blocks
    out: list[tuple[str, str, str, str, Any]] = []
    feeds = {c.dst: c for c in diagram.connections if isinstance(blocks[c.dst], Affine)}
    for c in diagram.connections:
        g = blocks[c.src]
        if isinstance(blocks[c.dst], Affine):
            continue
        if isinstance(g, Table) and c.src_port not in (g.names or ()):
            raise ParameterError(f"`diagram`: the connection {c} leaves table {g.name!r} by "
                                 f"its vector port; connect its columns by name "
                                 f"({g.names}).")
        if not isinstance(g, Affine):
            if c.transform is not None and not isinstance(c.transform, (LinearTransform,
                                                                        ValueMapping)):
                raise ParameterError(f"`diagram`: the connection {c} has a transform SSP 1.0 "
                                     f"cannot carry (a LinearTransform or ValueMapping can).")
            out.append((c.src, c.src_port, c.dst, c.dst_port, c.transform))
            continue
        up = feeds.get(c.src)
        if g.inputs["in"] != 1 or up is None or isinstance(blocks[up.src], Affine):
            raise ParameterError(f"`diagram`: Affine block {g.name!r} must be of size 1 and "
                                 f"fed by an FMU block to be an SSP linear transformation.")
        out.append((up.src, up.src_port, c.dst, c.dst_port,
                    LinearTransform(float(g.factor[0]), float(g.offset[0]))))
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
