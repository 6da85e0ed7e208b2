"""libcosim's system files: :func:`read_osp` reads an ``OspSystemStructure.xml`` (the
Open Simulation Platform interface specification, OSP-IS 0.1) into a
:class:`~automaton.Diagram`, as :func:`~components.fmi.ssp.read_ssp` reads an SSD:

- one :class:`~components.fmi.block.FMUBlock` per ``Simulator`` (``name``, ``source``
  relative to the file; a ``stepSize`` other than the base step becomes the block's
  ``period``), its ``InitialValues`` (``Real``, ``Integer``, ``Boolean``, ``String``)
  as start values set before initialisation;
- one connection per ``VariableConnection`` (two ``Variable`` elements, ``simulator`` and
  ``name``: the one whose FMU variable is an output feeds the other);
- a ``VariableGroupConnection`` connects two variable groups as connected sets: the
  groups are those of each FMU's ``<fmu>_OspModelDescription.xml`` beside it (a group
  element of any type with a ``name``, holding ``Variable ref=...`` and nested groups),
  their variables paired in document order, each pair connected from the output to the
  input;
- ``StartTime`` as the default experiment's start, ``BaseStepSize`` as the fixed
  step (``diagram.ssp.step``, which ``hycosim run-ssp`` uses).

Signal connections and functions (sums, linear transformations of signals) are refused
with one :class:`~automaton.exceptions.ParameterError` naming the element, as are
malformed files.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any
from xml.etree import ElementTree as ET

from hycosim.automaton.diagram import Diagram
from hycosim.automaton.exceptions import HycosimError, ParameterError, did_you_mean
from hycosim.automaton.validate import positive_float

from .block import FMUBlock
from .ssp import SSPInfo

__all__ = ["read_osp"]

_VALUE_TAGS = {"Real": float, "Integer": int, "Boolean": None, "String": str}


def _local(el: ET.Element) -> str:
    return el.tag.rpartition("}")[2]


def _bad(where: str, el: ET.Element, why: str) -> ParameterError:
    attrs = " ".join(f"{k}={v!r}" for k, v in el.attrib.items())
    return ParameterError(f"{where}: <{_local(el)}{' ' + attrs if attrs else ''}>: {why}")


def _child(el: ET.Element, name: str) -> ET.Element | None:
    return next((c for c in el if _local(c) == name), None)


def _text_number(where: str, el: ET.Element | None, default: float | None) -> float | None:
    if el is None:
        return default
    try:
        return float((el.text or "").strip())
    except ValueError:
        raise _bad(where, el, f"{(el.text or '').strip()!r} is not a number.") from None


def _value(where: str, iv: ET.Element) -> Any:
    kids = [c for c in iv if _local(c) in _VALUE_TAGS]
    if len(kids) != 1 or "value" not in kids[0].attrib:
        raise _bad(where, iv, "an InitialValue holds one Real, Integer, Boolean or String "
                              "with a value.")
    kind, raw = _local(kids[0]), kids[0].attrib["value"]
    if kind == "Boolean":
        if raw.lower() not in ("true", "false", "1", "0"):
            raise _bad(where, kids[0], f"{raw!r} is not a Boolean.")
        return raw.lower() in ("true", "1")
    try:
        return _VALUE_TAGS[kind](raw)  # type: ignore[misc]
    except ValueError:
        raise _bad(where, kids[0], f"{raw!r} is not {'an' if kind == 'Integer' else 'a'} "
                                   f"{kind}.") from None


def _groups(fmu: Path) -> dict[str, list[str]]:
    """Each variable group of the FMU's ``_OspModelDescription.xml`` (nested ones too) ->
    its variables in document order."""
    path = fmu.with_name(fmu.stem + "_OspModelDescription.xml")
    if not path.is_file():
        return {}
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise ParameterError(f"{path.name}: not well-formed XML: {exc}.") from None
    holder = _child(root, "VariableGroups")
    out: dict[str, list[str]] = {}

    def walk(el: ET.Element) -> list[str]:
        names: list[str] = []
        for c in el:
            if _local(c) == "Variable":
                ref = c.attrib.get("ref", c.attrib.get("name"))
                if ref is None:
                    raise _bad(path.name, c, "a Variable needs ref.")
                names.append(ref)
            else:
                names += walk(c)
        if "name" in el.attrib:
            out[el.attrib["name"]] = names
        return names

    for g in ([] if holder is None else list(holder)):
        walk(g)
    return out


def read_osp(path: str | Path) -> Diagram:
    """Build a :class:`~automaton.Diagram` from libcosim's ``OspSystemStructure.xml``.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    Diagram
        ``diagram.ssp`` is an :class:`~components.fmi.ssp.SSPInfo` whose ``step`` is the
        base step size; ``diagram.default_experiment`` is ``(StartTime, None)``.

    Raises
    ------
    ParameterError
        For a missing file and every unsupported or malformed element (named).
    """
    path = Path(path)
    if not path.is_file():
        raise ParameterError(f"`path`: the OSP system structure {str(path)!r} does not exist.")
    where = path.name
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise ParameterError(f"{where}: not well-formed XML: {exc}.") from None
    if _local(root) != "OspSystemStructure":
        raise _bad(where, root, "the root element must be OspSystemStructure.")
    start = _text_number(where, _child(root, "StartTime"), 0.0)
    base = _text_number(where, _child(root, "BaseStepSize"), None)
    if base is not None:
        positive_float("BaseStepSize", base)
    algo = _child(root, "Algorithm")
    if algo is not None and (algo.text or "").strip() not in ("", "fixedStep"):
        raise _bad(where, algo, "only the fixedStep algorithm is supported.")
    d = Diagram()
    groups: dict[str, dict[str, list[str]]] = {}
    sims = _child(root, "Simulators")
    for sim in ([] if sims is None else list(sims)):
        if _local(sim) != "Simulator":
            raise _bad(where, sim, "unexpected element in Simulators.")
        name, src = sim.attrib.get("name"), sim.attrib.get("source")
        if not name or not src:
            raise _bad(where, sim, "a Simulator needs name and source.")
        fmu = (path.parent / src).resolve()
        if not fmu.is_file():
            raise _bad(where, sim, f"the source {src!r} is not in {str(path.parent)!r}.")
        values = {}
        ivs = _child(sim, "InitialValues")
        for iv in ([] if ivs is None else list(ivs)):
            if _local(iv) != "InitialValue" or "variable" not in iv.attrib:
                raise _bad(where, iv, "expected InitialValue with a variable.")
            values[iv.attrib["variable"]] = _value(where, iv)
        try:
            block = FMUBlock(name, fmu, parameters=values)
        except HycosimError as exc:
            raise _bad(where, sim, str(exc)) from None
        if "stepSize" in sim.attrib:
            try:
                h = float(sim.attrib["stepSize"])
            except ValueError:
                raise _bad(where, sim, f"stepSize={sim.attrib['stepSize']!r} is not a "
                                       f"number.") from None
            if base is None or abs(h - base) > 1e-12 * base:
                block.period = positive_float("stepSize", h)
        d.add(block)
        groups[name] = _groups(fmu)
    conns = _child(root, "Connections")
    for c in ([] if conns is None else list(conns)):
        kind = _local(c)
        if kind == "VariableConnection":
            ends = [(v.attrib.get("simulator", ""), v.attrib.get("name", "")) for v in c
                    if _local(v) == "Variable"]
            if len(ends) != 2:
                raise _bad(where, c, "a VariableConnection holds two Variable elements.")
            _connect(d, where, c, ends[0], ends[1])
        elif kind == "VariableGroupConnection":
            ends = [(v.attrib.get("simulator", ""), v.attrib.get("name", "")) for v in c
                    if _local(v) == "VariableGroup"]
            if len(ends) != 2:
                raise _bad(where, c, "a VariableGroupConnection holds two VariableGroup "
                                     "elements.")
            members = []
            for sim_name, group in ends:
                if sim_name not in groups:
                    raise _bad(where, c, f"no simulator {sim_name!r}"
                                         f"{did_you_mean(sim_name, groups)}.")
                if group not in groups[sim_name]:
                    raise _bad(where, c, f"the simulator {sim_name!r} has no variable group "
                                         f"{group!r}{did_you_mean(group, groups[sim_name])} "
                                         f"(its _OspModelDescription.xml).")
                members.append(groups[sim_name][group])
            if len(members[0]) != len(members[1]):
                raise _bad(where, c, f"the groups have {len(members[0])} and "
                                     f"{len(members[1])} variables; a connected set pairs "
                                     f"them one to one.")
            for a, b in zip(members[0], members[1], strict=True):
                _connect(d, where, c, (ends[0][0], a), (ends[1][0], b))
        else:
            raise _bad(where, c, f"{kind} is not supported (VariableConnection and "
                                 f"VariableGroupConnection are).")
    d.ssp = SSPInfo(path.name, base, None if base is None else  # type: ignore[attr-defined]
                    "BaseStepSize of the OSP system structure")
    d.default_experiment = (float(start or 0.0), None)
    return d


def _connect(d: Diagram, where: str, el: ET.Element, a: tuple[str, str],
             b: tuple[str, str]) -> None:
    """Connect two FMU variables, from the one that is an output to the other."""
    for sim, _ in (a, b):
        if sim not in d.blocks:
            raise _bad(where, el, f"no simulator {sim!r}{did_you_mean(sim, d.blocks)}.")
    ba, bb = d.blocks[a[0]], d.blocks[b[0]]
    if a[1] in ba.outputs and b[1] in bb.inputs:
        src, dst = a, b
    elif b[1] in bb.outputs and a[1] in ba.inputs:
        src, dst = b, a
    else:
        raise _bad(where, el, f"{a[0]}.{a[1]} and {b[0]}.{b[1]} are not an output and an "
                              f"input.")
    try:
        d.connect(f"{src[0]}.{src[1]}", f"{dst[0]}.{dst[1]}")
    except HycosimError as exc:
        raise _bad(where, el, str(exc)) from None
