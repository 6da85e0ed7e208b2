"""Scenarios: TOML files with a checked schema.

A scenario file sets any of the keys listed below; every key not set takes its
default. The schema is a tree of frozen dataclasses (:class:`Scenario`, its
sections :class:`Formation`, :class:`Reference`, :class:`Plant`,
:class:`Controller`, :class:`Disturbance`, :class:`Output` and the
``[[fault]]`` tables :class:`Fault`): every field declares its default, its
range or choices and its one-line doc in one place (:func:`rule`), and the
checks, this listing, the TOML dump, the dotted-key overrides and a sweep's run
keys all derive from it. :func:`load_scenario` returns a :class:`Scenario`
(``sc.controller["hybrid"].eps``); change one with :func:`dataclasses.replace`.

Built-in scenarios live next to this module in ``scenarios/``.

Relative paths in a scenario file (``plant.fmu``, a ``formation.topology``
file) are relative to the scenario file, so a scenario runs the same from any
working folder; paths given as overrides (``--set``, ``--plant``) are relative
to the working folder. The loaded scenario holds them made absolute. A
topology file fixes ``formation.agents`` (its number of nodes); setting both to
different numbers is an error. For an FMU plant, noise or a sine disturbance
with an empty ``plant.fmu_noise``, or a constant disturbance with an empty
``plant.fmu_disturbance``, is an error.

Overrides (:func:`load_scenario`'s ``overrides``, ``--set KEY=VALUE`` on the
command line, :func:`parse_set`) use dotted keys (``controller.hybrid.eps``,
``formation.k2``); a fault's key is ``fault.eta`` (every ``[[fault]]`` of the
scenario) or ``fault[0].eta`` (one of them), and ``fault`` alone replaces the
list, as in a sweep spec.

Every problem is a :class:`ParameterError` naming the scenario key: wrong
types (also inside arrays), NaN or inf in any number, values out of range,
``duration`` off the ``dt`` grid, and sizes whose estimated cost is
unreasonable (refused before anything is allocated, the estimate in the
message): the recorded trace (``duration / dt`` x the recorded values, limit
:data:`automaton.master.MAX_TRACE_BYTES`), the MPC's condensed matrices
(``controller.mpc.Np``, ``controller.tube.Np``, :data:`MAX_MPC_BYTES`) and the plant's RK4 sub-steps
(``plant.substeps``, :data:`MAX_RK4_STEPS`).

The keys (generated from the schema by :func:`scenario_keys`):

"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from hycosim.automaton.exceptions import ParameterError, did_you_mean
from hycosim.components.quadrotor.constants import DEFAULTS as QUADROTOR
from hycosim.components.quadrotor.constants import PARAMETERS, STATE_NAMES

from .controllers import KINDS, kinds, moved_keys, registered
from .controllers.mpc import MAX_MPC_BYTES
from .schema import (  # noqa: F401 (Check, rule, one_of: the schema's vocabulary, re-exported)
    Check,
    at_least_one,
    nonnegative,
    one_of,
    parse_assignments,
    positive,
    rule,
    three,
    three_positive,
    unit_interval,
)
from .schema import key as _key
from .schema import section as _section

__all__ = ["Check", "Controller", "DEFAULTS", "Disturbance", "Fault", "Formation",
           "MAX_MPC_BYTES", "MAX_RK4_STEPS", "Output", "Plant", "Reference", "Scenario",
           "add_set_option", "builtin_scenarios", "dump_scenario", "fault_overrides",
           "load_scenario", "parse_set", "plain", "read_toml", "rule", "run_identity",
           "refuse_unread", "scenario_files", "scenario_from_dict", "scenario_keys",
           "unread_keys"]

SCENARIO_DIR = Path(__file__).parent / "scenarios"


# -- the schema -----------------------------------------------------------------------------
@dataclass(frozen=True)
class Formation:
    """``[formation]``: the agents, their graph and the consensus law."""

    agents: int = _key(4, at_least_one, doc="number of agents (a topology file fixes it)")
    topology: str = _key("paper", doc="a built-in graph's name or a topology file "
                                      "(.csv, .json, .graphml)")
    leaders: tuple[int, ...] = _key((0,), doc="the pinned agents (0-based)")
    pinning: float = _key(1.0, positive, doc="the leaders' pinning gain")
    k1: float = _key(1.0, positive, doc="the consensus law's position gain")
    k2: float = _key(2.0, nonnegative, doc="the consensus law's velocity gain")
    offsets: tuple[tuple[float, ...], ...] = _key(
        ((0.0, 0.0, 0.0), (-1.0, 1.0, 0.0), (-2.0, 0.0, 0.0), (-1.0, -1.0, 0.0)),
        doc="the slots, agents x 3", unit="m")
    estimator_gain: float = _key(20.0, nonnegative, doc="the reference estimator's gain")
    sensing_range: float = _key(0.0, nonnegative, doc="neighbours farther are unseen "
                                                      "(0 = unlimited)", unit="m")
    observer_bandwidth: float = _key(0.0, nonnegative, doc="the disturbance observer "
                                     "(Assumption 5; 0 = none)", unit="rad/s")
    slot_error_limit: float = _key(5.0, positive, doc="an agent farther from its slot is a "
                                   "formation loss, exit 5 (raise it for a large formation "
                                   "that converges slowly)", unit="m")


@dataclass(frozen=True)
class Reference:
    """``[reference]``: the leader's path."""

    kind: str = _key("circle", one_of("circle", "hover"), doc="the path")
    radius: float = _key(3.0, nonnegative, doc="the circle's radius", unit="m")
    period: float = _key(30.0, positive, doc="the circle's period", unit="s")
    altitude: float = _key(2.0, doc="the flight altitude", unit="m")


_QDOC = {name: (unit, doc) for name, _, unit, doc in PARAMETERS}


def _q(name: str):
    """A QuadrotorParams field as a plant key (its default, unit and doc from
    :data:`components.quadrotor.constants.PARAMETERS`)."""
    return _key(QUADROTOR[name], positive, doc=_QDOC[name][1], unit=_QDOC[name][0])


@dataclass(frozen=True)
class Plant:
    """``[plant]``: the quadrotors, Python or an FMU, and an FMU's variable mapping."""

    kind: str = _key("python", one_of("python", "fmu"), doc="the plant")
    substeps: int = _key(1, at_least_one, doc="RK4 sub-steps per step")
    fmu: str = _key("", doc="the FMU's path (empty: hycosim's own quadrotor FMU, built on "
                            "demand)")
    fmu_version: int = _key(2, one_of(2, 3), doc="FMI version of our own FMU")
    fmu_thrusts: tuple[str, ...] = _key(("T1", "T2", "T3", "T4"), doc="the FMU's 4 thrust "
                                        "inputs")
    fmu_states: tuple[str, ...] = _key(tuple(STATE_NAMES), doc="the FMU's 12 state outputs")
    fmu_noise: tuple[str, ...] = _key(("n1", "n2", "n3"), doc="the FMU's 3 attitude noise "
                                      "inputs, or []")
    fmu_disturbance: tuple[str, ...] = _key(("d1", "d2", "d3"), doc="the FMU's 3 "
                                            "translational disturbance inputs, or []")
    fmu_initial_states: tuple[str, ...] = _key(tuple(f"{n}0" for n in STATE_NAMES),
                                               doc="the FMU's 12 initial-state parameters, "
                                                   "or []")
    fmu_parameters: dict[str, float] = _key({}, doc="a table FMU variable = number of start "
                                                    "values passed to the FMU (its mass, say)")
    fmu_check: bool = _key(True, doc="run the hover-trim check of "
                                     "hycosim.components.quadrotor.fmu_fleet first")
    # Model mismatch: the plant differs from the model the controllers are designed on.
    inertia_scale: tuple[float, ...] = _key((1.0, 1.0, 1.0), three_positive,
                                            doc="the plant's true inertia over Ixx, Iyy, Izz "
                                                "(the controllers keep the nominal ones)")
    rotor_lag: float = _key(0.0, nonnegative, doc="a first-order rotor thrust lag the "
                                                  "controllers do not model (0 = none)",
                            unit="s")
    input_delay: int = _key(0, one_of(0, 1), doc="samples of delay on the torque command "
                                                 "the controllers do not model")
    m: float = _q("m")
    Ixx: float = _q("Ixx")
    Iyy: float = _q("Iyy")
    Izz: float = _q("Izz")
    l: float = _q("l")  # noqa: E741 (the arm length's name in the model)
    C: float = _q("C")
    t_max: float = _q("t_max")
    g: float = _q("g")


def _tables() -> dict[str, Any]:
    """Every registered architecture's table at its defaults: kind -> settings."""
    return {a.kind: a.settings() for a in registered()}


@dataclass(frozen=True)
class Controller:
    """``[controller]``: the attitude controller's kind, what every kind shares (the
    torque-rate bound, offset-free prediction, the rotor allocation) and one table
    ``[controller.<kind>]`` per registered architecture (:mod:`studies.controllers`):
    ``sc.controller["mpc"].Np``, ``sc.controller.settings`` (the kind's own)."""

    kind: str = _key("hybrid", KINDS, doc="the attitude controller (one of the tables below)")
    du_max: tuple[float, ...] = _key((0.3, 0.3, 0.03), three_positive,
                                     doc="the torque change per step", unit="N m")
    offset_free: bool = _key(False, doc="estimate a constant torque disturbance and let the "
                                        "MPC and the tube compensate it")
    estimator_gain: float = _key(0.2, unit_interval, doc="the offset-free estimate's filter "
                                                         "gain per sample")
    allocation: str = _key("none", one_of("none", "known", "estimated"),
                           doc="the rotor commands: the plain mixer; fault-aware allocation "
                               "with the fault schedule's or estimated efficiencies")
    # State bounds of the MPC family (issue 32; to move into the controllers' own tables):
    # soft with an exact penalty for the MPC, hard and tightened by the mRPI set for the tube.
    angle_bound: tuple[float, ...] = _key((0.0, 0.0, 0.0), nonnegative, three, unit="rad",
                                          doc="bound on the attitude error's magnitude per "
                                              "axis, MPC and tube (0 = none)")
    rate_bound: tuple[float, ...] = _key((0.0, 0.0, 0.0), nonnegative, three, unit="rad/s",
                                         doc="bound on the attitude rate error's magnitude "
                                             "per axis, MPC and tube (0 = none)")
    #: kind -> its settings (the ``[controller.<kind>]`` tables).
    tables: dict[str, Any] = field(default_factory=_tables, metadata={"tables": True})

    def __getitem__(self, kind: str) -> Any:
        """The ``[controller.<kind>]`` table."""
        try:
            return self.tables[kind]
        except KeyError:
            raise ParameterError(f"`controller` has no table {kind!r}; the tables: "
                                 f"{', '.join(self.tables)}{did_you_mean(kind, self.tables)}."
                                 ) from None

    @property
    def settings(self) -> Any:
        """The table of the scenario's kind."""
        return self[self.kind]

    def __getattr__(self, name: str) -> Any:
        """A table as an attribute: ``sc.controller.hybrid.eps``, ``.pid_attitude`` for
        ``[controller.pid-attitude]``."""
        tables = self.__dict__.get("tables") or {}  # (none yet while a copy is made)
        for kind in (name, name.replace("_", "-")):
            if kind in tables:
                return tables[kind]
        raise AttributeError(f"`controller` has no key or table {name!r}.")


@dataclass(frozen=True)
class Disturbance:
    """``[disturbance]``: noise, a constant push, a sine, the tube's bound, bursts."""

    noise_sigma: tuple[float, ...] = _key((0.0, 0.0, 0.0), nonnegative, three,
                                          doc="white attitude noise", unit="rad/s^2")
    noise_start: float = _key(0.0, nonnegative, doc="the noise's onset", unit="s")
    constant: tuple[float, ...] = _key((0.0, 0.0, 0.0), three,
                                       doc="a constant translational push", unit="m/s^2")
    constant_start: float = _key(0.0, nonnegative, doc="the push's onset", unit="s")
    sine_amplitude: tuple[float, ...] = _key((0.0, 0.0, 0.0), three,
                                             doc="a high-frequency attitude sine",
                                             unit="rad/s^2")
    sine_frequency: tuple[float, ...] = _key((0.0, 0.0, 0.0), nonnegative, three,
                                             doc="the sine's frequencies", unit="Hz")
    sine_start: float = _key(0.0, nonnegative, doc="the sine's onset", unit="s")
    tube_noise_bound: tuple[float, ...] = _key(
        (3.0, 3.0, 0.3), nonnegative, three, unit="rad/s^2",
        doc="the tube's W: it must cover the noise clip 3 sigma plus the sine amplitude")
    burst_period: float = _key(0.0, nonnegative, doc="noise on only for burst_on s of every "
                                                     "burst_period (0 = continuous)", unit="s")
    burst_on: float = _key(0.0, nonnegative, doc="the noise's time on per burst_period",
                           unit="s")
    vertex: bool = _key(False, doc="W's worst case on the attitude accelerations: "
                                   "+-tube_noise_bound per axis, a square wave at "
                                   "vertex_frequency, seeded phase")
    vertex_start: float = _key(0.0, nonnegative, doc="the worst case's onset", unit="s")
    vertex_frequency: tuple[float, ...] = _key(
        (0.0, 0.0, 0.0), nonnegative, three, unit="Hz",
        doc="its switching frequency per axis (0: the MPC loop's most sensitive one, the "
            "peak gain from w to the angle error)")


@dataclass(frozen=True)
class Fault:
    """``[[fault]]``: a rotor losing efficiency."""

    agent: int = _key(0, doc="the agent (0-based)")
    rotor: int = _key(0, doc="the rotor, 0..3")
    eta: float = _key(1.0, doc="the remaining efficiency, in [0, 1]")
    t_start: float = _key(0.0, doc="the fault's onset", unit="s")


@dataclass(frozen=True)
class Output:
    """``[output]``: how a run records its trace (``hycosim run --record-every``,
    ``--float32`` override it)."""

    record_every: int = _key(1, at_least_one, doc="record every K-th step (and the last); "
                             "the rate metrics then need every step and are null")
    dtype: str = _key("float64", one_of("float64", "float32"),
                      doc="the recorded signals' type (float32: half the memory and file)")


@dataclass(frozen=True)
class Scenario:
    """A loaded scenario: the top-level keys and the sections (see the module)."""

    name: str = _key("custom", doc="the scenario's name (the run folder's)", runs=False)
    duration: float = _key(30.0, positive, doc="the flight, a multiple of dt", unit="s")
    dt: float = _key(0.01, positive, doc="the step", unit="s")
    seed: int = _key(1, Check("be >= 0", lambda v: v >= 0), doc="the noise's seed", runs=False)
    formation: Formation = _section(Formation, "the agents, their graph, the consensus law")
    reference: Reference = _section(Reference, "the leader's path")
    plant: Plant = _section(Plant, "the quadrotors")
    controller: Controller = _section(Controller, "the attitude loop")
    disturbance: Disturbance = _section(Disturbance, "what pushes the agents")
    fault: tuple[Fault, ...] = field(default=(), metadata={"doc": "rotor faults "
                                                                  "([[fault]] tables)"})
    output: Output = _section(Output, "the trace's recording", optional=True)
    #: The file the scenario was loaded from (not a key).
    source: str = field(default="", metadata={"internal": True})


def _keys(cls) -> list[dataclasses.Field]:
    return [f for f in fields(cls) if not f.metadata.get("internal")]


_SCALARS = frozenset((int, float, str, bool))


def plain(obj) -> Any:
    """A schema object (or a value in one) as plain TOML/JSON data: dataclasses as dicts,
    tuples as lists; :class:`Scenario` without ``source``."""
    kind = type(obj)
    if kind in _SCALARS:
        return obj
    if kind is tuple or kind is list:  # (scalars inline: 4096 offsets rows stay cheap)
        return [v if type(v) in _SCALARS else plain(v) for v in obj]
    if dataclasses.is_dataclass(obj):
        out = {}
        for f in _keys(type(obj)):
            v = getattr(obj, f.name)
            if f.metadata.get("tables"):  # [controller.<kind>]: keys of the section itself
                out.update({k: plain(t) for k, t in v.items()})
            else:
                out[f.name] = plain(v)
        return out
    if isinstance(obj, dict):
        return {k: plain(v) for k, v in obj.items()}
    return obj


_DEFAULTS: dict[tuple, dict[str, Any]] = {}


def defaults() -> dict[str, Any]:
    """The defaults as plain data, derived from the schema and the registered
    architectures' tables (the key checks merge into a copy)."""
    now = kinds()
    if now not in _DEFAULTS:
        _DEFAULTS.clear()
        _DEFAULTS[now] = plain(Scenario())
    return _DEFAULTS[now]


#: The built-in defaults as plain data (:func:`defaults` follows later registrations).
DEFAULTS: dict[str, Any] = defaults()
_FAULT_KEYS = plain(Fault())
#: Keys whose value is a table kept whole (not a section): ``plant.fmu_parameters``.
TABLE_KEYS = tuple(f"{s.name}.{k.name}" for s in _keys(Scenario) if "section" in s.metadata
                   for k in _keys(s.metadata["section"])
                   if "checks" in k.metadata and k.default_factory is not dataclasses.MISSING
                   and isinstance(k.default_factory(), dict))


def scenario_keys() -> list[tuple[str, str, Any, str, str]]:
    """Every scenario key as ``(key, unit, default, range, doc)``, from the schema (the
    module's listing; ``range`` joins the key's rules, empty where it has none)."""
    out = []

    def add(prefix: str, cls) -> None:
        for f in _keys(cls):
            if "section" in f.metadata:
                add(f"{prefix}{f.name}.", f.metadata["section"])
                continue
            if f.metadata.get("tables"):
                for a in registered():
                    add(f"{prefix}{a.kind}.", a.settings)
                continue
            if f.name == "fault":
                add("fault[i].", Fault)
                continue
            default = f.default_factory() if callable(f.default_factory) else f.default
            rng = ", ".join(c.phrase.removeprefix("be ") for c in f.metadata.get("checks", ()))
            out.append((prefix + f.name, f.metadata.get("unit", ""), plain(default), rng,
                        f.metadata["doc"]))

    add("", Scenario)
    return out


def _listing() -> str:
    lines = []
    for key, unit, default, rng, doc in scenario_keys():
        extra = "; ".join(x for x in (unit, rng) if x)
        lines.append(f"``{key}`` = ``{default!r}``{f' ({extra})' if extra else ''}\n"
                     f"    {doc}")
    return "\n".join(lines) + "\n"


if __doc__ is not None:  # (python -OO drops docstrings)
    __doc__ += _listing()

#: Values ``hycosim run`` records per agent and step (state 12, f_t 1, torque 3, thrusts 4,
#: attitude_ref 3, torque_cmd 3, mode 1, the automaton's mode and jump counter 2), and for
#: the reference (9): the basis of the trace-size estimate.
_RECORDED_PER_AGENT, _RECORDED_SHARED = 29, 9

#: The most RK4 sub-steps per agent a run may take (``duration / dt * substeps``): 1e7,
#: minutes of integration alone; beyond it a run would look hung.
MAX_RK4_STEPS = 10**7


def builtin_scenarios() -> list[str]:
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def read_toml(path: Path, what: str, hex_byte: bool = False) -> dict:
    """Read the TOML file ``path``; every failure is one :class:`ParameterError` naming
    ``what`` (```scenario` file``, ```spec` file``) and the file. ``hex_byte``: show a
    byte that is not UTF-8 as ``0xe9`` (else as ``b'\\xe9'``)."""
    try:
        data = path.read_bytes()
        if data.startswith(b"\xef\xbb\xbf"):  # a Windows editor's UTF-8 signature
            raise ParameterError(f"{what} {str(path)!r} starts with a byte-order mark (BOM), "
                                 f"which TOML does not allow; save it as UTF-8 without BOM.")
        return tomllib.loads(data.decode("utf-8"))
    except OSError as exc:
        raise ParameterError(f"{what} {str(path)!r} cannot be read: "
                             f"{exc.strerror or exc}.") from None
    except UnicodeDecodeError as exc:
        bad = f"{exc.object[exc.start]:#04x}" if hex_byte \
            else repr(exc.object[exc.start:exc.start + 1])
        raise ParameterError(f"{what} {str(path)!r} is not UTF-8 text (TOML must be): "
                             f"byte {exc.start} is {bad}.") from None
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{what} {str(path)!r} is not valid TOML: {exc}") from None


def load_scenario(ref: str | Path, overrides: dict | None = None) -> Scenario:
    """Load a built-in scenario by name or a TOML file; check it against the schema.

    Parameters
    ----------
    ref : str or Path
        A built-in scenario's name or a TOML file.
    overrides : dict, optional
        Dotted keys (``controller.hybrid.eps``, ``fault[0].eta``) and their values, applied
        after the file and checked like it.

    Returns
    -------
    Scenario
        The frozen, checked scenario (``source``: the file it came from).
    """
    ref = str(ref)
    path = SCENARIO_DIR / f"{ref}.toml" if ref in builtin_scenarios() else Path(ref)
    if not path.is_file():
        names = builtin_scenarios()
        raise ParameterError(f"`scenario` {ref!r} is neither a built-in scenario "
                             f"({', '.join(names)}) nor an existing file"
                             f"{did_you_mean(ref, names)}.")
    data = read_toml(path, "`scenario` file")
    sc = {k: (dict(v) if isinstance(v, dict) else v) for k, v in defaults().items()}
    _merge(sc, data, "")
    _resolve_paths(sc, path.parent)  # the file's own paths: relative to the file
    # where each key was set: 1 the file, 2 an override (a later level wins)
    given = {f"{sec}.{k}" if isinstance(v, dict) else sec: 1
             for sec, v in data.items() for k in (v if isinstance(v, dict) else [sec])}
    for key, value in fault_overrides(sc["fault"], dict(overrides or {})).items():
        section, _, name = key.rpartition(".")
        _merge(sc, _nest(section, name, value), "")
        given[key] = 2
    _resolve_paths(sc, Path.cwd())  # the overrides' paths: relative to the working folder
    _agents_from_topology(sc, given)
    out = replace(_frozen(Scenario, sc), source=str(path))
    _check(out)
    return out


def scenario_from_dict(data: dict) -> Scenario:
    """A plain dict of scenario keys (as :func:`plain` gives, or part of one: the rest
    take their defaults) as a checked :class:`Scenario`, e.g. the controller FMU's
    configuration; messages as for a file's keys."""
    sc = {k: (dict(v) if isinstance(v, dict) else v) for k, v in defaults().items()}
    _merge(sc, data, "")
    out = _frozen(Scenario, sc)
    _check(out)
    return out


def _frozen(cls, data: dict):
    """The schema object ``cls`` of merged, type-checked plain ``data`` (arrays as
    tuples, sections and faults as their dataclasses)."""
    kw: dict[str, Any] = {}
    for f in _keys(cls):
        if f.metadata.get("tables"):
            kw[f.name] = {a.kind: _frozen(a.settings, data[a.kind]) for a in registered()}
            continue
        v = data[f.name]
        if "section" in f.metadata:
            v = _frozen(f.metadata["section"], v)
        elif f.name == "fault":
            v = tuple(_frozen(Fault, ft) for ft in v)
        elif isinstance(v, list):
            v = tuple(tuple(x) if isinstance(x, list) else x for x in v)
        kw[f.name] = v
    return cls(**kw)


def _nest(section: str, name: str, value) -> dict:
    """``{a: {b: {name: value}}}`` of ``section`` ``a.b`` (a table in a section:
    ``controller.mpc``)."""
    out = {name: value}
    for part in reversed(section.split(".") if section else []):
        out = {part: out}
    return out


#: The topology files ``formation.topology`` may name (else it is a built-in graph's name).
TOPOLOGY_SUFFIXES = (".csv", ".json", ".graphml")


def _resolve_paths(sc: dict, base: Path) -> None:
    """Make the scenario's relative file paths absolute against ``base``."""
    p, f = sc["plant"], sc["formation"]
    if p["fmu"] and not Path(p["fmu"]).is_absolute():
        p["fmu"] = os.path.abspath(base / p["fmu"])
    if Path(f["topology"]).suffix.lower() in TOPOLOGY_SUFFIXES \
            and not Path(f["topology"]).is_absolute():
        f["topology"] = os.path.abspath(base / f["topology"])


def scenario_files(sc: Scenario) -> list[str]:
    """The files a run of ``sc`` reads: an FMU plant's FMU, a topology file."""
    out = []
    if sc.plant.kind == "fmu" and sc.plant.fmu:
        out.append(sc.plant.fmu)
    if Path(sc.formation.topology).suffix.lower() in TOPOLOGY_SUFFIXES:
        out.append(sc.formation.topology)
    return out


def run_identity(sc: Scenario) -> dict[str, Any]:
    """What of ``sc`` changes a run, as plain data: every key but those the schema marks
    ``runs=False`` (name, seed), an optional section (:func:`studies.schema.section`) only when it
    differs from its defaults."""
    return {k: v for k, v in _plain_keys(sc).items()
            if _field(k).metadata.get("runs", True)}


def _field(name: str) -> dataclasses.Field:
    return Scenario.__dataclass_fields__[name]


def _plain_keys(sc: Scenario) -> dict[str, Any]:
    """``plain(sc)`` without the optional sections left at their defaults."""
    return {f.name: plain(getattr(sc, f.name)) for f in _keys(Scenario)
            if not (f.metadata.get("optional")
                    and getattr(sc, f.name) == f.metadata["section"]())}


def _agents_from_topology(sc: dict, given: dict[str, int]) -> None:
    """A topology file fixes ``formation.agents``: an ``agents`` set with the topology or
    after it (an override) must agree with it; one set before it (in the file, when an
    override names the topology) gives way."""
    f = sc["formation"]
    if Path(f["topology"]).suffix.lower() not in TOPOLOGY_SUFFIXES:
        return
    from hycosim.components.formation.graph import load_topology

    try:
        n = load_topology(f["topology"]).n
    except ParameterError as exc:
        raise ParameterError(f"scenario key `formation.topology`: {exc}") from None
    if given.get("formation.agents", 0) >= given.get("formation.topology", 0) \
            and f["agents"] != n:
        raise ParameterError(f"scenario key `formation.agents` = {f['agents']} disagrees with "
                             f"the topology file {f['topology']!r}, which has {n} nodes; drop "
                             f"`formation.agents` (the file fixes it) or make it {n}.")
    f["agents"] = n


_FAULT_KEY = re.compile(r"^fault(?:\[(\d+)\])?\.(\w+)$")


def fault_overrides(base, overrides: dict, what: str = "scenario") -> dict:
    """``overrides`` with every ``fault.KEY`` / ``fault[i].KEY`` folded into one ``fault``
    list: the scenario's faults ``base`` (or the overrides' ``fault``) with those keys set.

    ``what`` names the keys in the messages: ``"scenario"`` (``--set``, ``load_scenario``)
    or ``"sweep"`` (a sweep spec's keys, whose ``fault`` must be a list of tables).
    """
    out, faults = {}, None
    src = overrides.get("fault", base)
    if what == "sweep" and "fault" in overrides and (
            not isinstance(src, list) or not all(isinstance(f, dict) for f in src)):
        raise ParameterError(f"sweep key `fault` must be a list of fault tables "
                             f"({{agent, rotor, eta, ...}}); got {src!r}.")
    for key, value in overrides.items():
        m = _FAULT_KEY.match(key)
        if m is None:
            out[key] = value
            continue
        if faults is None:
            faults = [plain(ft) if isinstance(ft, Fault) else dict(ft) for ft in src] \
                if isinstance(src, (list, tuple)) else []
        if not faults:
            raise ParameterError(
                f"scenario key `{key}` needs a fault to set, but the scenario has no [[fault]] "
                f"table." if what == "scenario" else
                f"sweep key `{key}` needs a fault to set, but the base scenario has no "
                f"[[fault]] table.")
        i = m.group(1)
        if i is not None and int(i) >= len(faults):
            raise ParameterError(f"{what} key `{key}`: {'the ' if what == 'scenario' else ''}"
                                 f"fault index must be in [0, {len(faults) - 1}]; got {i}.")
        for ft in faults if i is None else [faults[int(i)]]:
            ft[m.group(2)] = value
    if faults is not None:
        out["fault"] = faults
    return out


def parse_set(items: list[str] | None, option: str = "--set") -> dict[str, Any]:
    """``KEY=VALUE`` strings (``--set`` on the command line) as scenario overrides: a TOML
    value, else the text (:func:`studies.schema.parse_assignments`, whose rules these
    are; NaN and inf are refused with the key named).

    Raises
    ------
    ParameterError
        An item without ``=``, with an empty key, or a non-finite number.
    """
    return parse_assignments(items, option=option)


def add_set_option(parser) -> None:
    """Add ``--set KEY=VALUE`` (repeatable) to an argparse ``parser``; read the values with
    :func:`parse_set`."""
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="set a scenario key, repeatable: dotted keys as in a sweep spec "
                             "(controller.hybrid.eps=0.001, formation.k2=3, fault[0].eta=0.8, "
                             "disturbance.noise_sigma=[1,1,0.1]); VALUE is a TOML value "
                             "(finite numbers), else a string; options such as --duration "
                             "take precedence")


#: Keys only the FMU plant reads (``plant.kind = "fmu"``).
_FMU_KEYS = ("fmu", "fmu_version", "fmu_thrusts", "fmu_states", "fmu_noise", "fmu_disturbance",
             "fmu_initial_states", "fmu_parameters", "fmu_check")
#: Disturbance keys that act only with another one: key -> (the key it needs, its test).
_NEEDS = {
    "noise_start": ("noise_sigma", lambda d: any(d.noise_sigma)),
    "burst_period": ("noise_sigma", lambda d: any(d.noise_sigma)),
    "burst_on": ("burst_period", lambda d: d.burst_period > 0),
    "constant_start": ("constant", lambda d: any(d.constant)),
    "sine_frequency": ("sine_amplitude", lambda d: any(d.sine_amplitude)),
    "sine_start": ("sine_amplitude", lambda d: any(d.sine_amplitude)),
    "vertex_start": ("vertex", lambda d: d.vertex),
    "vertex_frequency": ("vertex", lambda d: d.vertex),
}


def _tables_read(sc: Scenario, kind: str) -> set[str]:
    """The ``[controller.<kind>]`` tables a run of ``sc`` with controller ``kind`` reads:
    its own, those it uses, and the MPC's where the vertex disturbance takes its frequency
    from the MPC loop."""
    from .controllers import architecture

    read = {kind, *architecture(kind).uses}
    d = sc.disturbance
    if d.vertex and not all(d.vertex_frequency):
        read.add("mpc")
    return read


def unread_keys(sc: Scenario, keys, kinds: tuple[str, ...] | None = None) -> dict[str, str]:
    """Of the dotted scenario ``keys`` (as ``--set`` gives them), those no run of ``sc``
    reads, each with why: an FMU plant's key for the Python plant (and the Python plant's
    ``substeps`` for an FMU; ``fmu_version``, our own FMU's, beside ``fmu``), a
    ``[controller.<kind>]`` table the controller does not read (``kinds``: the controllers
    the runs use, default the scenario's), a disturbance key whose disturbance is off.
    Such a key would be taken without a word and change nothing."""
    kinds = kinds or (sc.controller.kind,)
    out: dict[str, str] = {}
    p, d = sc.plant, sc.disturbance
    for full in keys:
        section, _, rest = full.partition(".")
        name = rest.split(".")[0]
        if section == "plant" and name in _FMU_KEYS and p.kind != "fmu":
            out[full] = (f"only the FMU plant reads it (plant.kind = \"fmu\"); this run's "
                         f"plant is {p.kind!r}")
        elif section == "plant" and name == "fmu_version" and p.fmu:
            out[full] = (f"it is the FMI version of hycosim's own FMU, and plant.fmu names "
                         f"another ({p.fmu!r})")
        elif section == "plant" and name == "substeps" and p.kind == "fmu":
            out[full] = "only the Python plant reads it; this run's plant is an FMU"
        elif section == "controller" and "." in rest and name in sc.controller.tables:
            read = set().union(*(_tables_read(sc, k) for k in kinds))
            if name not in read:
                ctl = " or ".join(repr(k) for k in kinds)
                out[full] = (f"the controller {ctl} reads the tables "
                             f"{', '.join(f'[controller.{t}]' for t in sorted(read))}, not "
                             f"[controller.{name}]; choose the controller with controller.kind "
                             f"(--controller)")
        elif section == "disturbance" and name in _NEEDS:
            need, on = _NEEDS[name]
            if not on(d):
                out[full] = f"it acts only with `disturbance.{need}` set, which is off here"
    return out


def refuse_unread(sc: Scenario, keys, option: str = "--set",
                  kinds: tuple[str, ...] | None = None) -> None:
    """``ParameterError`` for the first key of ``keys`` that no run of ``sc`` reads
    (:func:`unread_keys`), naming it (as ``option KEY``; with ``option`` empty, as a
    sweep's varied key), why and the keys of its section that do reach the run."""
    unread = unread_keys(sc, keys, kinds)
    if not unread:
        return
    full, why = next(iter(unread.items()))
    section = full.partition(".")[0]
    if section == "controller":  # the keys of the controller's own table
        own = (kinds or (sc.controller.kind,))[0]
        where, prefix = f"[controller.{own}]", f"controller.{own}."
    else:
        where, prefix = f"the {section} keys this run reads", f"{section}."
    cands = [k for k, *_ in scenario_keys()
             if k.startswith(prefix) and k not in unread_keys(sc, [k], kinds)]
    shown = ", ".join(cands[:12]) + (", ..." if len(cands) > 12 else "")
    label = f"`{option} {full}`" if option else f"the varied key `{full}`"
    raise ParameterError(f"{label} would not reach the run: {why}; {where}: "
                         f"{shown or 'none'}.")


def dump_scenario(sc: Scenario) -> str:
    """A loaded scenario as TOML text that :func:`load_scenario` reads back to the same
    scenario (paths are absolute in a loaded scenario, so it loads from anywhere)."""
    import tomli_w

    return tomli_w.dumps(_plain_keys(sc))


def _merge(dst: dict, src: dict, where: str) -> None:
    for key, value in src.items():
        full = f"{where}.{key}" if where else key
        if key not in dst and where == "controller" and key in moved_keys():
            _moved(dst, key, value)
            continue
        if key not in dst:
            raise ParameterError(f"unknown scenario key `{full}`{_hint(key, dst, where)}; "
                                 f"allowed here: {', '.join(sorted(dst))}.")
        if key == "fault":
            if not isinstance(value, list) or not all(isinstance(f, dict) for f in value):
                raise ParameterError(f"scenario key `fault` must be an array of tables "
                                     f"([[fault]] sections); got {value!r}.")
            dst[key] = [_fault(f, i) for i, f in enumerate(value)]
        elif key == "fmu_parameters":
            dst[key] = _fmu_parameters(value, full)
        elif isinstance(dst[key], dict):
            if not isinstance(value, dict):
                raise ParameterError(f"scenario key `{full}` must be a table; got {value!r}.")
            dst[key] = dict(dst[key])  # (DEFAULTS' tables stay untouched)
            _merge(dst[key], value, full)
        else:
            dst[key] = _typed(full, dst[key], value)


def _hint(key: str, dst: dict, where: str) -> str:
    """A close match among the keys here; in ``[controller]`` also among its tables' keys
    (``epsilon``: did you mean 'hybrid.eps'?)."""
    hint = did_you_mean(key, dst)
    if hint or where != "controller":
        return hint
    import difflib

    inner: dict[str, str] = {}
    for t, table in dst.items():
        for f in table if isinstance(table, dict) else ():
            inner.setdefault(f, f"{t}.{f}")  # (the first table: mpc's Np before the tube's)
    close = difflib.get_close_matches(key, list(inner), n=1)
    return f" (did you mean {inner[close[0]]!r}?)" if close else ""


def _moved(dst: dict, key: str, value) -> None:
    """An old flat ``[controller]`` key: set where it moved, with a deprecation warning
    (an old scenario file or run folder still loads and runs the same)."""
    import warnings

    to = moved_keys()[key]
    warnings.warn(f"scenario key `controller.{key}` moved to "
                  f"{' and '.join(f'`controller.{t}`' for t in to)} (the table of each "
                  f"architecture that reads it); the flat key will be refused in a later "
                  f"release.", FutureWarning, stacklevel=4)
    for t in to:
        kind, name = t.split(".")
        table = dst[kind] = dict(dst[kind])
        table[name] = _typed(f"controller.{t}", table[name], value)


def _fault(f: dict, i: int) -> dict:
    out = dict(_FAULT_KEYS)
    for k, v in f.items():
        if k not in out:
            raise ParameterError(f"unknown scenario key `fault[{i}].{k}`"
                                 f"{did_you_mean(k, out)}; allowed: {', '.join(out)}.")
        out[k] = _typed(f"fault[{i}].{k}", out[k], v)
    return out


def _fmu_parameters(value, full: str) -> dict[str, float]:
    if not isinstance(value, dict):
        raise ParameterError(f"scenario key `{full}` must be a table of FMU variable = number; "
                             f"got {value!r}.")
    out = {}
    for k, v in value.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ParameterError(f"scenario key `{full}.{k}` must be a number; got {v!r}.")
        out[k] = float(v)
    return out


def _check_fmu_mapping(sc: Scenario) -> None:
    """An FMU plant: the mapped lists have the right lengths, and every configured
    disturbance has an FMU input to go to (else it would be dropped silently)."""
    p, d = sc.plant, sc.disturbance
    for key, n, optional in (("fmu_thrusts", 4, False), ("fmu_states", 12, False),
                             ("fmu_noise", 3, True), ("fmu_disturbance", 3, True),
                             ("fmu_initial_states", 12, True)):
        v = getattr(p, key)
        if len(v) != n and not (optional and not v):
            raise ParameterError(f"scenario key `plant.{key}` must list {n} FMU variable names"
                                 f"{' (or none)' if optional else ''}; got {list(v)!r}.")
    for key, what, used in (("fmu_noise", "attitude noise", ("noise_sigma", "sine_amplitude")),
                            ("fmu_disturbance", "translational disturbance", ("constant",))):
        on = [k for k in used if any(getattr(d, k))]
        if on and not getattr(p, key):
            raise ParameterError(
                f"scenario key `plant.{key}` is empty, so the FMU would get no {what}, but "
                f"{' and '.join(f'`disturbance.{k}` = {list(getattr(d, k))}' for k in on)} "
                f"configure(s) it; map the FMU's 3 {what} inputs in `plant.{key}` or set "
                f"{' and '.join(f'`disturbance.{k}`' for k in on)} to zeros.")


def _numbers(value: list) -> list | None:
    """A list of lists of numbers as floats in one vectorised pass (``formation.offsets``
    of a large fleet), or None when anything is off (the element-wise path then names
    the element)."""
    if not all(type(row) is list for row in value):
        return None
    flat = [x for row in value for x in row]
    if not all(type(x) is float or type(x) is int for x in flat):
        return None
    import numpy as np

    try:
        arr = np.array(value, dtype=float)
    except ValueError:  # ragged: the shape check names it
        return None
    if not np.isfinite(arr).all():
        return None
    return arr.tolist()


def _typed(full: str, default, value):
    """``value`` checked against the type of ``default`` (arrays element by element, like
    their first default element); numbers must be finite."""
    if isinstance(default, bool):
        ok = isinstance(value, bool)
    elif isinstance(default, int):
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif isinstance(default, float):
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        if ok and not math.isfinite(value):
            raise ParameterError(f"scenario key `{full}` must be a finite number; got {value!r}.")
        value = float(value) if ok else value
    elif isinstance(default, str):
        ok = isinstance(value, str)
    elif isinstance(default, list):
        ok = isinstance(value, (list, tuple))  # (a tuple: a loaded scenario's array)
        value = list(value) if ok else value
        if ok and default:
            fast = _numbers(value) if len(value) > 16 and isinstance(default[0], list) \
                and isinstance(default[0][0], float) else None
            value = fast if fast is not None else \
                [_typed(f"{full}[{i}]", default[0], v) for i, v in enumerate(value)]
    else:  # pragma: no cover
        ok = True
    if not ok:
        raise ParameterError(f"scenario key `{full}` must be of type {type(default).__name__}; "
                             f"got {value!r}.")
    return value


def _rules(obj, prefix: str) -> None:
    """Every field's range rules (:func:`rule`), sections first to last."""
    for f in _keys(type(obj)):
        v = getattr(obj, f.name)
        if "section" in f.metadata:
            _rules(v, f"{prefix}{f.name}.")
            continue
        if f.metadata.get("tables"):
            for kind, table in v.items():
                _rules(table, f"{prefix}{kind}.")
            continue
        for c in f.metadata.get("checks", ()):
            if not c.test(v):
                hint = did_you_mean(str(v), [str(a) for a in c.allowed]) if c.allowed else ""
                raise ParameterError(f"scenario key `{prefix}{f.name}` must {c.phrase}; got "
                                     f"{plain(v)!r}{hint}.")
    check = getattr(obj, "check", None)  # a table's rules across its fields
    if check is not None:
        check(prefix.removesuffix("."))


def _check(sc: Scenario) -> None:
    _rules(sc, "")
    _check_sizes(sc)
    f, dist = sc.formation, sc.disturbance
    n = f.agents
    if len(f.offsets) != n or any(len(o) != 3 for o in f.offsets):
        why = f" (one per node of the topology file {f.topology!r})" \
            if Path(f.topology).suffix.lower() in TOPOLOGY_SUFFIXES else ""
        raise ParameterError(f"scenario key `formation.offsets` must be {n} rows of 3 numbers"
                             f"{why}; got {plain(f.offsets)!r}.")
    if dist.burst_period and not 0.0 < dist.burst_on <= dist.burst_period:
        raise ParameterError(f"scenario key `disturbance.burst_on` must be in (0, burst_period = "
                             f"{dist.burst_period!r}]; got {dist.burst_on!r}.")
    if sc.plant.kind == "fmu":
        _check_fmu_mapping(sc)
    for i, ft in enumerate(sc.fault):
        if not 0 <= ft.agent < n or ft.rotor not in (0, 1, 2, 3) or not 0.0 <= ft.eta <= 1.0:
            raise ParameterError(f"scenario key `fault[{i}]` needs agent in [0, {n - 1}], rotor "
                                 f"in 0..3 and eta in [0, 1]; got {plain(ft)!r}.")
    from hycosim.components.formation.graph import build_topology

    try:
        topo = build_topology(f.topology, n, list(f.leaders), f.pinning)
        topo.check()
    except ParameterError as exc:
        raise ParameterError(f"scenario key `formation.topology`: {exc}") from None


def _check_sizes(sc: Scenario) -> None:
    """Refuse, before anything is allocated, a run whose estimated cost is unreasonable."""
    from hycosim.automaton.master import MAX_TRACE_BYTES, recorded_samples

    span = sc.duration / sc.dt
    steps = round(span)
    if abs(span - steps) > 1e-9 * max(1.0, span):
        raise ParameterError(f"scenario key `duration` must be a whole number of steps "
                             f"`dt` = {sc.dt!r} s; got {sc.duration!r} ({span:.6g} steps).")
    n = sc.formation.agents
    samples = recorded_samples(steps, sc.output.record_every)
    width = 4.0 if sc.output.dtype == "float32" else 8.0
    need = width * samples * (_RECORDED_SHARED + _RECORDED_PER_AGENT * n)
    if need > MAX_TRACE_BYTES:
        every = f" (recorded every {sc.output.record_every})" \
            if sc.output.record_every > 1 else ""
        raise ParameterError(f"scenario keys `duration` / `dt` = {sc.duration:g} / "
                             f"{sc.dt:g} s mean {steps:.3g} steps{every}: a trace of about "
                             f"{need / 2**30:.3g} GiB for {n} agents; the limit is "
                             f"{MAX_TRACE_BYTES / 2**30:.3g} GiB (`output.record_every` "
                             f"records fewer samples).")
    work = steps * sc.plant.substeps
    if work > MAX_RK4_STEPS:
        raise ParameterError(f"scenario key `plant.substeps` = {sc.plant.substeps} means "
                             f"{work:.3g} RK4 sub-steps per agent over {steps} steps; the limit "
                             f"is {MAX_RK4_STEPS:.3g}.")

