"""Scenarios: TOML files with a checked schema.

A scenario file sets any of the keys below; every key not set takes its
default. Top level: ``name``, ``duration`` (s, > 0, a multiple of ``dt``),
``dt`` (s, > 0), ``seed`` (int >= 0). Sections:

``[formation]``
    agents, topology (name or file), leaders (0-based), pinning, k1, k2,
    offsets (agents x 3, m), estimator_gain, sensing_range (m, 0 =
    unlimited), observer_bandwidth (rad/s, 0 = no disturbance observer;
    Assumption 5), slot_error_limit (m, > 0: an agent farther than this from
    its slot is a formation loss, exit 5; default 5 m, raise it for a large
    formation that converges slowly)
``[reference]``
    kind ("circle" or "hover"), radius (m), period (s), altitude (m)
``[plant]``
    kind ("python" or "fmu"), substeps, the QuadrotorParams fields m, Ixx,
    Iyy, Izz, l, C, t_max, g; for an FMU plant: fmu (path; empty = hycosim's
    own quadrotor FMU, built on demand), fmu_version (2 or 3, for our own),
    and the variable mapping fmu_thrusts (4 inputs), fmu_states (12 outputs),
    fmu_noise (3 inputs or []), fmu_disturbance (3 inputs or []),
    fmu_initial_states (12 parameters or []), fmu_parameters (a table
    name = number of start values passed to the FMU, e.g. its mass), fmu_check
    (true: run the hover-trim check of ``components.quadrotor.fmu_fleet``
    first). Noise or a sine disturbance with an empty fmu_noise, or a constant
    disturbance with an empty fmu_disturbance, is an error.
``[controller]``
    kind ("hybrid", "mpc", "tube", "pid", "pid-attitude", "lqr": the tube's LQR gain
    clipped onto the torque and rate bounds, "pd": a PD on the attitude error xi with
    gains I pd_omega^2 and 2 pd_zeta pd_omega I, clipped onto the torque bounds), Np, Nc,
    q_angle,
    q_rate, r_rate, du_max (3, N m per step), eps, hysteresis, dwell,
    dwell_edges ("both": the dwell holds on MPC -> TUBE and TUBE -> MPC;
    "to-mpc": on TUBE -> MPC only),
    lqr_q_angle, lqr_q_rate, lqr_r, solver, offset_free (estimate a constant
    torque disturbance and let the MPC and the tube compensate it),
    estimator_gain (in (0, 1], the estimate's filter gain per sample),
    pid_tuning (the attitude PID's gains: "default", poles at about 15 rad/s
    with damping 0.8; or "tube", the proportional and derivative gains of the
    tube's ancillary LQR feedback per axis, hence the same closed-loop
    bandwidth), pid_omega (rad/s, > 0: the attitude PID's natural frequency, damping
    0.8, overriding pid_tuning; 0: by pid_tuning), pd_omega, pd_zeta (the "pd"
    controller), switching (the hybrid's switching law: "error", the paper's guard
    ||e_Theta||_inf - eps with hysteresis and dwell; "constraint", the primary MPC's
    unconstrained plan using more than switch_level of a bound; "disturbance", the
    one-step model residual, filtered over 0.2 s and scaled by the tube's W, above
    switch_level; "random", TUBE in a seeded random share switch_level of slots of
    switch_period s, the time-sharing null), switch_level (> 0), switch_period (s,
    > 0); the "constraint" and "disturbance" laws use a hysteresis band of 10 % of
    switch_level and the dwell, "random" neither,
    allocation (the rotor commands: "none", the plain mixer;
    "known", fault-aware allocation with the fault schedule's efficiencies;
    "estimated", fault-aware allocation with efficiencies estimated from a
    torque-disturbance estimate, see ``components.quadrotor.allocation``;
    both layouts)
``[disturbance]``
    noise_sigma (3, rad/s^2), noise_start, constant (3, m/s^2),
    constant_start, sine_amplitude (3, rad/s^2) and sine_frequency (3, Hz) of
    a high-frequency attitude disturbance from sine_start, tube_noise_bound
    (3, rad/s^2: the W of the tube; it must cover the noise clip 3 sigma plus
    the sine amplitude for the tube's guarantee), burst_period and burst_on (s: with
    burst_period > 0 the noise is on only during the first burst_on seconds of every
    burst_period after noise_start, calm in between; 0 = continuous)
``[[fault]]``
    agent, rotor (0-3), eta (0-1), t_start

Built-in scenarios live next to this module in ``scenarios/``.

Relative paths in a scenario file (``plant.fmu``, a ``formation.topology``
file) are relative to the scenario file, so a scenario runs the same from any
working folder; paths given as overrides (``--set``, ``--plant``) are relative
to the working folder. The loaded scenario holds them made absolute. A
topology file fixes ``formation.agents`` (its number of nodes); setting both to
different numbers is an error.

Overrides (:func:`load_scenario`'s ``overrides``, ``--set KEY=VALUE`` on the
command line, :func:`parse_set`) use dotted keys (``controller.eps``,
``formation.k2``); a fault's key is ``fault.eta`` (every ``[[fault]]`` of the
scenario) or ``fault[0].eta`` (one of them), and ``fault`` alone replaces the
list, as in a sweep spec.

Every problem is a :class:`ParameterError` naming the scenario key: wrong
types (also inside arrays), NaN or inf in any number, values out of range,
``duration`` off the ``dt`` grid, and sizes whose estimated cost is
unreasonable (refused before anything is allocated, the estimate in the
message): the recorded trace (``duration / dt`` x the recorded values, limit
:data:`automaton.master.MAX_TRACE_BYTES`), the MPC's condensed matrices
(``controller.Np``, :data:`MAX_MPC_BYTES`) and the plant's RK4 sub-steps
(``plant.substeps``, :data:`MAX_RK4_STEPS`).
"""

from __future__ import annotations

import copy
import math
import os
import re
import tomllib
from pathlib import Path
from typing import Any

from automaton.exceptions import ParameterError, did_you_mean
from components.quadrotor.constants import DEFAULTS as QUADROTOR
from components.quadrotor.constants import STATE_NAMES

__all__ = ["DEFAULTS", "MAX_MPC_BYTES", "MAX_RK4_STEPS", "add_set_option", "builtin_scenarios",
           "dump_scenario", "load_scenario", "parse_set"]

SCENARIO_DIR = Path(__file__).parent / "scenarios"

DEFAULTS: dict[str, Any] = {
    "name": "custom", "duration": 30.0, "dt": 0.01, "seed": 1,
    "formation": {"agents": 4, "topology": "paper", "leaders": [0], "pinning": 1.0, "k1": 1.0,
                  "k2": 2.0, "offsets": [[0.0, 0.0, 0.0], [-1.0, 1.0, 0.0], [-2.0, 0.0, 0.0],
                                         [-1.0, -1.0, 0.0]],
                  "estimator_gain": 20.0, "sensing_range": 0.0,
                  "observer_bandwidth": 0.0, "slot_error_limit": 5.0},
    "reference": {"kind": "circle", "radius": 3.0, "period": 30.0, "altitude": 2.0},
    "plant": {"kind": "python", "substeps": 1, "fmu": "", "fmu_version": 2,
              "fmu_thrusts": ["T1", "T2", "T3", "T4"],
              "fmu_states": list(STATE_NAMES),
              "fmu_noise": ["n1", "n2", "n3"], "fmu_disturbance": ["d1", "d2", "d3"],
              "fmu_initial_states": [f"{n}0" for n in STATE_NAMES],
              "fmu_parameters": {}, "fmu_check": True, **QUADROTOR},
    "controller": {"kind": "hybrid", "Np": 20, "Nc": 15, "q_angle": 1000.0, "q_rate": 10.0,
                   "r_rate": 1.0, "du_max": [0.3, 0.3, 0.03], "eps": 0.0007,
                   "hysteresis": 0.0001, "dwell": 0.5, "lqr_q_angle": 2000.0,
                   "lqr_q_rate": 20.0, "lqr_r": 0.05, "solver": "daqp",
                   "offset_free": False, "estimator_gain": 0.2, "pid_tuning": "default",
                   "dwell_edges": "both", "pid_omega": 0.0, "pd_omega": 30.0,
                   "pd_zeta": 1.0, "switching": "error", "switch_level": 0.5,
                   "switch_period": 0.5, "allocation": "none"},
    "disturbance": {"noise_sigma": [0.0, 0.0, 0.0], "noise_start": 0.0,
                    "constant": [0.0, 0.0, 0.0], "constant_start": 0.0,
                    "sine_amplitude": [0.0, 0.0, 0.0], "sine_frequency": [0.0, 0.0, 0.0],
                    "sine_start": 0.0,
                    "tube_noise_bound": [3.0, 3.0, 0.3], "burst_period": 0.0,
                    "burst_on": 0.0},
    "fault": [],
}
_FAULT_KEYS = {"agent": 0, "rotor": 0, "eta": 1.0, "t_start": 0.0}
_CHOICES = {("reference", "kind"): ("circle", "hover"), ("plant", "kind"): ("python", "fmu"),
            ("controller", "kind"): ("hybrid", "mpc", "tube", "pid", "pid-attitude", "lqr",
                                     "pd"),
            ("controller", "switching"): ("error", "constraint", "disturbance", "random"),
            ("controller", "solver"): ("daqp", "quadprog"),
            ("controller", "pid_tuning"): ("default", "tube"),
            ("controller", "dwell_edges"): ("both", "to-mpc"), ("plant", "fmu_version"): (2, 3),
            ("controller", "allocation"): ("none", "known", "estimated")}
_POSITIVE = {("", "duration"), ("", "dt"), ("formation", "k1"), ("formation", "pinning"),
             ("formation", "slot_error_limit"),
             ("reference", "period"), ("controller", "eps"), ("controller", "r_rate"),
             ("controller", "lqr_r"), ("controller", "pd_omega"), ("controller", "pd_zeta"),
             ("controller", "switch_level"), ("controller", "switch_period"), ("plant", "m"),
             ("plant", "Ixx"), ("plant", "Iyy"),
             ("plant", "Izz"), ("plant", "l"), ("plant", "C"), ("plant", "t_max"),
             ("plant", "g")}
_INTS = {("", "seed"), ("formation", "agents"), ("plant", "substeps"), ("controller", "Np"),
         ("controller", "Nc")}
_NONNEGATIVE = {("formation", "k2"), ("formation", "estimator_gain"),
                ("formation", "sensing_range"), ("formation", "observer_bandwidth"),
                ("reference", "radius"), ("controller", "q_angle"), ("controller", "q_rate"),
                ("controller", "hysteresis"), ("controller", "dwell"),
                ("controller", "lqr_q_angle"), ("controller", "lqr_q_rate"),
                ("controller", "pid_omega"), ("disturbance", "burst_period"),
                ("disturbance", "burst_on"),
                ("disturbance", "noise_sigma"), ("disturbance", "noise_start"),
                ("disturbance", "constant_start"), ("disturbance", "sine_frequency"),
                ("disturbance", "sine_start"), ("disturbance", "tube_noise_bound")}

#: Values ``hycosim run`` records per agent and step (state 12, f_t 1, torque 3, thrusts 4,
#: attitude_ref 3, torque_cmd 3, mode 1, the automaton's mode and jump counter 2), and for
#: the reference (9): the basis of the trace-size estimate.
_RECORDED_PER_AGENT, _RECORDED_SHARED = 29, 9

#: The largest condensed MPC (about 8 (Np n)(Np n + 2 Np m) bytes for the attitude model,
#: n = 6, m = 3): 256 MiB. The paper's Np = 20 needs 0.1 MiB; Np = 600 builds in ~15 s.
MAX_MPC_BYTES = 256 * 2**20

#: The most RK4 sub-steps per agent a run may take (``duration / dt * substeps``): 1e7,
#: minutes of integration alone; beyond it a run would look hung.
MAX_RK4_STEPS = 10**7


def builtin_scenarios() -> list[str]:
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def load_scenario(ref: str | Path, overrides: dict | None = None) -> dict:
    """Load a built-in scenario by name or a TOML file; check it against the schema."""
    ref = str(ref)
    path = SCENARIO_DIR / f"{ref}.toml" if ref in builtin_scenarios() else Path(ref)
    if not path.is_file():
        names = builtin_scenarios()
        raise ParameterError(f"`scenario` {ref!r} is neither a built-in scenario "
                             f"({', '.join(names)}) nor an existing file"
                             f"{did_you_mean(ref, names)}.")
    try:
        data = tomllib.loads(path.read_bytes().decode("utf-8"))
    except OSError as exc:
        raise ParameterError(f"`scenario` file {str(path)!r} cannot be read: "
                             f"{exc.strerror or exc}.") from None
    except UnicodeDecodeError as exc:
        raise ParameterError(f"`scenario` file {str(path)!r} is not UTF-8 text (TOML must be): "
                             f"byte {exc.start} is {exc.object[exc.start:exc.start + 1]!r}."
                             ) from None
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"`scenario` file {str(path)!r} is not valid TOML: {exc}") from None
    sc = copy.deepcopy(DEFAULTS)
    _merge(sc, data, "")
    _resolve_paths(sc, path.parent)  # the file's own paths: relative to the file
    # where each key was set: 1 the file, 2 an override (a later level wins)
    given = {f"{sec}.{k}" if isinstance(v, dict) else sec: 1
             for sec, v in data.items() for k in (v if isinstance(v, dict) else [sec])}
    for key, value in _fault_keys(sc["fault"], dict(overrides or {})).items():
        section, _, name = key.rpartition(".")
        _merge(sc, _nest(section, name, value), "")
        given[key] = 2
    _resolve_paths(sc, Path.cwd())  # the overrides' paths: relative to the working folder
    _agents_from_topology(sc, given)
    _check(sc)
    sc["source"] = str(path)
    return sc


def _nest(section: str, name: str, value) -> dict:
    return {name: value} if not section else {section: {name: value}}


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


def _agents_from_topology(sc: dict, given: dict[str, int]) -> None:
    """A topology file fixes ``formation.agents``: an ``agents`` set with the topology or
    after it (an override) must agree with it; one set before it (in the file, when an
    override names the topology) gives way."""
    f = sc["formation"]
    if Path(f["topology"]).suffix.lower() not in TOPOLOGY_SUFFIXES:
        return
    from components.formation.graph import load_topology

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


def _fault_keys(base: list[dict], overrides: dict) -> dict:
    """``overrides`` with every ``fault.KEY`` / ``fault[i].KEY`` folded into one ``fault``
    list: the scenario's faults ``base`` (or the overrides' ``fault``) with those keys set."""
    out, faults = {}, None
    for key, value in overrides.items():
        m = _FAULT_KEY.match(key)
        if m is None:
            out[key] = value
            continue
        if faults is None:
            src = overrides.get("fault", base)
            faults = [dict(ft) for ft in src] if isinstance(src, list) else []
        if not faults:
            raise ParameterError(f"scenario key `{key}` needs a fault to set, but the scenario "
                                 f"has no [[fault]] table.")
        i = m.group(1)
        if i is not None and int(i) >= len(faults):
            raise ParameterError(f"scenario key `{key}`: the fault index must be in "
                                 f"[0, {len(faults) - 1}]; got {i}.")
        for ft in faults if i is None else [faults[int(i)]]:
            ft[m.group(2)] = value
    if faults is not None:
        out["fault"] = faults
    return out


def parse_set(items: list[str] | None, option: str = "--set") -> dict[str, Any]:
    """``KEY=VALUE`` strings (``--set`` on the command line) as scenario overrides.

    ``VALUE`` is read as a TOML value (``0.001``, ``true``, ``[1, 2, 3]``, ``"text"``);
    what is not TOML is taken as a string, so ``formation.topology=my.csv`` needs no
    quotes. A key given twice keeps its last value.

    Raises
    ------
    ParameterError
        An item without ``=`` or with an empty key.
    """
    out: dict[str, Any] = {}
    for item in items or []:
        key, eq, text = item.partition("=")
        key = key.strip()
        if not eq or not key:
            raise ParameterError(f"`{option}` must be KEY=VALUE (e.g. controller.eps=0.001); "
                                 f"got {item!r}.")
        try:
            value = tomllib.loads(f"v = {text.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = text.strip()
        out[key] = value
    return out


def add_set_option(parser) -> None:
    """Add ``--set KEY=VALUE`` (repeatable) to an argparse ``parser``; read the values with
    :func:`parse_set`."""
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="set a scenario key, repeatable: dotted keys as in a sweep spec "
                             "(controller.eps=0.001, formation.k2=3, fault[0].eta=0.8, "
                             "disturbance.noise_sigma=[1,1,0.1]); VALUE is a TOML value, "
                             "else a string; options such as --duration take precedence")


def dump_scenario(sc: dict) -> str:
    """A loaded scenario as TOML text that :func:`load_scenario` reads back to the same
    scenario (paths are absolute in a loaded scenario, so it loads from anywhere)."""
    import tomli_w

    return tomli_w.dumps({k: v for k, v in sc.items() if k != "source"})


def _merge(dst: dict, src: dict, where: str) -> None:
    for key, value in src.items():
        full = f"{where}.{key}" if where else key
        if key not in dst:
            raise ParameterError(f"unknown scenario key `{full}`{did_you_mean(key, dst)}; "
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
            _merge(dst[key], value, full)
        else:
            dst[key] = _typed(full, dst[key], value)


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


def _check_fmu_mapping(sc: dict) -> None:
    """An FMU plant: the mapped lists have the right lengths, and every configured
    disturbance has an FMU input to go to (else it would be dropped silently)."""
    p, d = sc["plant"], sc["disturbance"]
    for key, n, optional in (("fmu_thrusts", 4, False), ("fmu_states", 12, False),
                             ("fmu_noise", 3, True), ("fmu_disturbance", 3, True),
                             ("fmu_initial_states", 12, True)):
        if len(p[key]) != n and not (optional and not p[key]):
            raise ParameterError(f"scenario key `plant.{key}` must list {n} FMU variable names"
                                 f"{' (or none)' if optional else ''}; got {p[key]!r}.")
    for key, what, used in (("fmu_noise", "attitude noise", ("noise_sigma", "sine_amplitude")),
                            ("fmu_disturbance", "translational disturbance", ("constant",))):
        on = [k for k in used if any(d[k])]
        if on and not p[key]:
            raise ParameterError(
                f"scenario key `plant.{key}` is empty, so the FMU would get no {what}, but "
                f"{' and '.join(f'`disturbance.{k}` = {d[k]}' for k in on)} configure(s) it; "
                f"map the FMU's 3 {what} inputs in `plant.{key}` or set "
                f"{' and '.join(f'`disturbance.{k}`' for k in on)} to zeros.")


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
        ok = isinstance(value, list)
        if ok and default:
            value = [_typed(f"{full}[{i}]", default[0], v) for i, v in enumerate(value)]
    else:  # pragma: no cover
        ok = True
    if not ok:
        raise ParameterError(f"scenario key `{full}` must be of type {type(default).__name__}; "
                             f"got {value!r}.")
    return value


def _check(sc: dict) -> None:
    def get(section, key):
        return sc[key] if not section else sc[section][key]

    for section, key in _POSITIVE:
        if get(section, key) <= 0:
            raise ParameterError(f"scenario key `{(section + '.') if section else ''}{key}` must "
                                 f"be > 0; got {get(section, key)!r}.")
    for section, key in _INTS - {("", "seed")}:
        if get(section, key) < 1:
            raise ParameterError(f"scenario key `{section}.{key}` must be >= 1; got "
                                 f"{get(section, key)!r}.")
    if sc["seed"] < 0:
        raise ParameterError(f"scenario key `seed` must be >= 0; got {sc['seed']!r}.")
    for section, key in _NONNEGATIVE:
        v = get(section, key)
        if min(v if isinstance(v, list) else [v], default=0.0) < 0:
            raise ParameterError(f"scenario key `{section}.{key}` must be >= 0; got {v!r}.")
    _check_sizes(sc)
    for (section, key), allowed in _CHOICES.items():
        v = get(section, key)
        if v not in allowed:
            raise ParameterError(f"scenario key `{section}.{key}` must be one of {allowed}; "
                                 f"got {v!r}{did_you_mean(str(v), [str(a) for a in allowed])}.")
    c = sc["controller"]
    if c["Nc"] > c["Np"]:
        raise ParameterError(f"scenario key `controller.Nc` must be <= `controller.Np` = "
                             f"{c['Np']}; got {c['Nc']}.")
    f = sc["formation"]
    n = f["agents"]
    if len(f["offsets"]) != n or any(len(o) != 3 for o in f["offsets"]):
        why = f" (one per node of the topology file {f['topology']!r})" \
            if Path(f["topology"]).suffix.lower() in TOPOLOGY_SUFFIXES else ""
        raise ParameterError(f"scenario key `formation.offsets` must be {n} rows of 3 numbers"
                             f"{why}; got {f['offsets']!r}.")
    for key in ("noise_sigma", "constant", "tube_noise_bound", "sine_amplitude",
                "sine_frequency"):
        v = sc["disturbance"][key]
        if len(v) != 3:
            raise ParameterError(f"scenario key `disturbance.{key}` must have 3 numbers; got "
                                 f"{v!r}.")
    if not 0.0 < c["estimator_gain"] <= 1.0:
        raise ParameterError(f"scenario key `controller.estimator_gain` must be in (0, 1]; got "
                             f"{c['estimator_gain']!r}.")
    if len(c["du_max"]) != 3 or min(c["du_max"]) <= 0:
        raise ParameterError(f"scenario key `controller.du_max` must be 3 numbers > 0; got "
                             f"{c['du_max']!r}.")
    if c["switching"] == "random" and c["switch_level"] > 1.0:
        raise ParameterError(f"scenario key `controller.switch_level` is the tube's time share "
                             f"with switching = 'random' and must be in (0, 1]; got "
                             f"{c['switch_level']!r}.")
    dist = sc["disturbance"]
    if dist["burst_period"] and not 0.0 < dist["burst_on"] <= dist["burst_period"]:
        raise ParameterError(f"scenario key `disturbance.burst_on` must be in (0, burst_period = "
                             f"{dist['burst_period']!r}]; got {dist['burst_on']!r}.")
    if sc["plant"]["kind"] == "fmu":
        _check_fmu_mapping(sc)
    for i, ft in enumerate(sc["fault"]):
        if not 0 <= ft["agent"] < n or ft["rotor"] not in (0, 1, 2, 3) \
                or not 0.0 <= ft["eta"] <= 1.0:
            raise ParameterError(f"scenario key `fault[{i}]` needs agent in [0, {n - 1}], rotor "
                                 f"in 0..3 and eta in [0, 1]; got {ft!r}.")
    from components.formation.graph import build_topology

    try:
        topo = build_topology(f["topology"], n, f["leaders"], f["pinning"])
        topo.check()
    except ParameterError as exc:
        raise ParameterError(f"scenario key `formation.topology`: {exc}") from None


def _check_sizes(sc: dict) -> None:
    """Refuse, before anything is allocated, a run whose estimated cost is unreasonable."""
    from automaton.master import MAX_TRACE_BYTES

    span = sc["duration"] / sc["dt"]
    steps = round(span)
    if abs(span - steps) > 1e-9 * max(1.0, span):
        raise ParameterError(f"scenario key `duration` must be a whole number of steps "
                             f"`dt` = {sc['dt']!r} s; got {sc['duration']!r} ({span:.6g} steps).")
    n = sc["formation"]["agents"]
    need = 8.0 * (steps + 1) * (_RECORDED_SHARED + _RECORDED_PER_AGENT * n)
    if need > MAX_TRACE_BYTES:
        raise ParameterError(f"scenario keys `duration` / `dt` = {sc['duration']:g} / "
                             f"{sc['dt']:g} s mean {steps:.3g} steps: a trace of about "
                             f"{need / 2**30:.3g} GiB for {n} agents; the limit is "
                             f"{MAX_TRACE_BYTES / 2**30:.3g} GiB.")
    c = sc["controller"]
    nx, nu = 6, 3
    need = 8.0 * (c["Np"] * nx) * (c["Np"] * nx + 2 * c["Np"] * nu) + 8.0 * (c["Nc"] * nu) ** 2
    if need > MAX_MPC_BYTES:
        raise ParameterError(f"scenario key `controller.Np` = {c['Np']} means condensed MPC "
                             f"matrices of about {need / 2**20:.3g} MiB; the limit is "
                             f"{MAX_MPC_BYTES / 2**20:.3g} MiB.")
    work = steps * sc["plant"]["substeps"]
    if work > MAX_RK4_STEPS:
        raise ParameterError(f"scenario key `plant.substeps` = {sc['plant']['substeps']} means "
                             f"{work:.3g} RK4 sub-steps per agent over {steps} steps; the limit "
                             f"is {MAX_RK4_STEPS:.3g}.")
