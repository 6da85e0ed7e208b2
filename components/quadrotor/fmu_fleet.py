"""The formation's plant as N quadrotor FMUs behind the fleet's ports, and the
checks that keep a foreign FMU from swapping in silently wrong.

Conventions an FMU must follow (the same as :mod:`components.quadrotor.plant`):
the 12 states are ``x, y, z, vx, vy, vz, phi, theta, psi, dphi, dtheta, dpsi``
(m, m/s, rad, rad/s; z up, Z-Y-X Euler angles); the 4 thrust inputs are in N in
the rotor order of eqs. (6)-(9): ``tau1 = l (T4 - T2)``, ``tau2 = l (T1 - T3)``,
``tau3 = C (T2 + T4 - T1 - T3)`` (in a right-handed body frame with z up:
rotor 1 on -x, 2 on -y, 3 on +x, 4 on +y; rotors 2 and 4 turn so that their
drag yaws positive); noise inputs are
attitude accelerations in rad/s^2 and disturbance inputs translational
accelerations in m/s^2.

The checks are separate functions, independent of the fleet's port handling:
:func:`check_fmu_variables` (every mapped variable exists with the right
causality), :func:`check_fmu_units` (declared units: converted where the FMU's unit
converts into hycosim's, refused where it does not) and
:func:`check_hover_trim` (the FMU reproduces the initial state, stays put at
hover thrust, and turns about the right axes).
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
from hycosim.automaton.block import Block
from hycosim.automaton.exceptions import ParameterError, did_you_mean
from hycosim.automaton.validate import as_array, positive_int

from ..fmi.block import FMUBlock, read_description
from ..fmi.units import declared_unit, fmu_unit_definitions, unit_conversion
from .plant import STATE_NAMES, QuadrotorParams, _unmix_matrix, fleet_ports

__all__ = ["FMUFleet", "check_fmu_variables", "check_fmu_units",
           "check_hover_trim", "EXPECTED_UNITS", "HOVER_TOLERANCE"]

_STATE_UNITS = ("m",) * 3 + ("m/s",) * 3 + ("rad",) * 3 + ("rad/s",) * 3

#: Units hycosim feeds or expects per mapping (one per variable, or one for all).
EXPECTED_UNITS: dict[str, tuple[str, ...]] = {
    "thrusts": ("N",), "states": _STATE_UNITS, "initial_states": _STATE_UNITS,
    "noise": ("rad/s2",), "disturbance": ("m/s2",)}
_PARAM_UNITS = {"m": "kg", "Ixx": "kg.m2", "Iyy": "kg.m2", "Izz": "kg.m2", "l": "m", "C": "m",
                "t_max": "N", "g": "m/s2"}

#: Hover-trim check: horizon (s), and how far positions (m) and angles (rad) may move.
HOVER_TOLERANCE = {"horizon": 0.5, "position": 1e-3, "angle": 1e-3}


def check_fmu_variables(md, mapping: Mapping[str, tuple[Sequence[str], Sequence[str]]],
                        fmu_name: str = "the FMU") -> None:
    """Check that every mapped variable exists with an allowed causality.

    Parameters
    ----------
    md : fmpy ModelDescription
    mapping : mapping of label -> (variable names, allowed causalities)
        The label names the setting in the error (e.g. ``"scenario key
        `plant.fmu_thrusts`"``).
    fmu_name : str
        How the FMU is named in the error.

    Raises
    ------
    ParameterError
        Naming the label, the variable, and the FMU's variables of that causality.
    """
    variables = {v.name: v for v in md.modelVariables}
    for label, (names, causalities) in mapping.items():
        avail = [v.name for v in md.modelVariables if v.causality in causalities]
        for n in names:
            v = variables.get(n)
            if v is not None and v.causality in causalities:
                continue
            want = "/".join(causalities)
            what = f"has no {want} {n!r}{did_you_mean(n, avail)}" if v is None else \
                f"declares {n!r} as {v.causality}, not as {want}"
            raise ParameterError(f"{label}: {fmu_name} {what}; its {want}s: "
                                 f"{', '.join(avail) or 'none'}.")


def check_fmu_units(md, mapping: Mapping[str, tuple[str, Sequence[str]]],
                    fmu_name: str = "the FMU",
                    units: Mapping[str, str] | None = None) -> dict[str, tuple[float, float]]:
    """The unit conversions of the mapped variables, or an error where there is none.

    A variable whose declared unit differs from hycosim's (:data:`EXPECTED_UNITS`) is
    converted when the two units have the same SI base-unit exponents (the FMU's
    ``UnitDefinitions``, else :data:`components.fmi.units.KNOWN_UNITS`): ``deg`` for an
    angle, ``deg/s`` for a rate. Otherwise (``m`` where an angle is expected, a unit
    nobody defines) the mapping is refused: never a value exchanged in the wrong unit.

    Parameters
    ----------
    md : fmpy ModelDescription
    mapping : mapping of label -> (kind, variable names)
        ``kind`` is a key of :data:`EXPECTED_UNITS` or ``"parameters"`` (then
        the hycosim parameter names of :class:`QuadrotorParams` are checked
        where the FMU variable is named like them). The label names the setting
        in the error (e.g. ``"scenario key `plant.fmu_states`"``).
    fmu_name : str
    units : mapping of variable name -> unit, optional
        The unit a variable really exchanges where its declaration is wrong (it
        replaces the declared one).

    Returns
    -------
    dict of variable name -> (scale, offset)
        For each variable to convert: ``hycosim value = scale * FMU value + offset``
        (variables in hycosim's unit, or that declare none, are not listed).

    Raises
    ------
    ParameterError
        Naming the setting, the variable, both units and how to fix it.
    """
    variables = {v.name: v for v in md.modelVariables}
    defs = fmu_unit_definitions(md)
    units = dict(units or {})
    out = {}
    for label, (kind, names) in mapping.items():
        if kind == "parameters":
            want = [_PARAM_UNITS.get(n) for n in names]
        else:
            exp = EXPECTED_UNITS[kind]
            want = list(exp) if len(exp) == len(names) else [exp[0]] * len(names)
        for n, w in zip(names, want, strict=True):
            v = variables.get(n)
            unit = units.get(n) or (None if v is None else declared_unit(v))
            if w is None or not unit:
                continue
            try:
                conv = unit_conversion(unit, w, defs)
            except ParameterError as exc:
                given = "is given" if n in units else "declares"
                raise ParameterError(
                    f"{label}: {fmu_name} {given} unit {unit!r} for {n!r}, where hycosim "
                    f"exchanges {w!r}, and {exc}; map a variable in {w!r} (or in a unit of its "
                    f"dimension) there, or, if the FMU's declaration is wrong, correct it in "
                    f"its modelDescription.xml (FMUFleet's `units={{{n!r}: {w!r}}}` "
                    f"overrides it).") from None
            if conv != (1.0, 0.0):
                out[n] = conv
    return out


class _UnitMap:
    """The conversions of one FMU's mapped ports and start values: hycosim's units on
    the ports, the FMU's inside."""

    def __init__(self, conv: Mapping[str, tuple[float, float]],
                 ports: Mapping[str, Sequence[str]]):
        self.conv = dict(conv)
        self.ports = {}
        for port, names in ports.items():
            if any(n in self.conv for n in names):
                a = np.array([self.conv.get(n, (1.0, 0.0)) for n in names])
                self.ports[port] = (a[:, 0].copy(), a[:, 1].copy())

    def to_fmu(self, port: str, x: np.ndarray) -> np.ndarray:
        c = self.ports.get(port)
        return x if c is None else (x - c[1]) / c[0]

    def from_fmu(self, port: str, y: np.ndarray) -> np.ndarray:
        c = self.ports.get(port)
        return y if c is None else c[0] * y + c[1]

    def start(self, values: Mapping[str, float]) -> dict:
        return {k: (v - self.conv[k][1]) / self.conv[k][0] if k in self.conv else v
                for k, v in values.items()}


def _unit_map(path, ports: Mapping[str, Sequence[str]], initial_states: Sequence[str],
              parameters: Sequence[str], units: Mapping[str, str] | None) -> _UnitMap:
    """The :class:`_UnitMap` of the FMU at ``path`` for ports named like the mapping kinds
    (``thrusts``, ``states``, ``noise``, ``disturbance``)."""
    md = read_description(path)
    mapping = {f"`{k}`": (k, list(v)) for k, v in ports.items() if v}
    if initial_states:
        mapping["`initial_states`"] = ("initial_states", list(initial_states))
    mapping["`parameters`"] = ("parameters", list(parameters))
    conv = check_fmu_units(md, mapping, f"the FMU {Path(path).name!r}", units)
    return _UnitMap(conv, {"thrusts": ports["thrusts"], "state": ports["states"],
                           **{k: ports[k] for k in ("noise", "disturbance") if ports.get(k)}})


def _hover_state() -> np.ndarray:
    # Distinct non-zero position and yaw: hovering at any yaw is an equilibrium, and a value
    # read back under the wrong name shows.
    x = np.zeros(12)
    x[[0, 1, 2, 8]] = [0.7, -0.4, 1.3, 0.3]
    return x


def check_hover_trim(path, params: QuadrotorParams, *,
                     thrusts: Sequence[str] = ("T1", "T2", "T3", "T4"),
                     states: Sequence[str] = STATE_NAMES, initial_states: Sequence[str] = (),
                     noise: Sequence[str] = (), disturbance: Sequence[str] = (),
                     parameters: Mapping[str, float] | None = None,
                     where: Mapping[str, str] | None = None, dt: float = 0.01,
                     units: Mapping[str, str] | None = None) -> None:
    """Check an FMU against hycosim's state order, rotor layout and mass.

    Three probes, each on a fresh instance of the FMU at ``path`` with the
    variable mapping of :class:`FMUFleet` (``noise`` and ``disturbance`` inputs,
    when mapped, are fed zeros):

    1. read-back: with ``initial_states`` mapped, the outputs at t = 0 must
       equal a state with 12 distinct values set through them (catches a
       mis-ordered ``states`` or ``initial_states`` list);
    2. hover: at a hover state (position (0.7, -0.4, 1.3) m, yaw 0.3 rad; the
       FMU's own initial state when ``initial_states`` is empty), fed
       ``m g / 4`` per rotor with ``params``, positions must stay within
       ``HOVER_TOLERANCE["position"]`` and angles within ``["angle"]`` over
       ``["horizon"]`` s (catches a wrong mass or gravity, and angles mixed up);
    3. axes: a small roll, pitch and yaw torque through the inverse mixer must
       turn the FMU about that axis, with that sign (catches a thrust order
       that is not the rotor layout, and swapped angle pairs).

    Parameters
    ----------
    path : str or Path
        The FMU.
    params : QuadrotorParams
        What the controllers assume (mass, gravity, arm, yaw coefficient).
    thrusts, states, initial_states, noise, disturbance : sequence of str
        The FMU's variable names, as for :class:`FMUFleet`.
    parameters : mapping of str to float, optional
        Start values passed to the FMU.
    where : mapping of str to str, optional
        How the messages name the settings ``"thrusts"``, ``"states"``,
        ``"initial_states"`` and ``"mass"`` (e.g. as scenario keys).
    dt : float
        Step of the probes, s.
    units : mapping of str to str, optional
        As for :class:`FMUFleet`: the probes exchange hycosim's units, converted as the
        fleet converts them.

    Raises
    ------
    ParameterError
        One line saying what looks wrong and which setting to fix.
    """
    label = {"thrusts": "`thrusts`", "states": "`states`", "initial_states": "`initial_states`",
             "mass": "`params.m`", **(where or {})}
    ins = {"thrusts": list(thrusts)}
    for port, names_ in (("noise", noise), ("disturbance", disturbance)):
        if names_:
            ins[port] = list(names_)

    conv = _unit_map(path, {"states": states, **ins}, initial_states, list(parameters or {}),
                     units)

    def run(x0, T, n_steps):
        start = conv.start({**(parameters or {}),
                            **dict(zip(initial_states, x0, strict=False))})
        block = FMUBlock("hover_check", path, inputs=ins, outputs={"state": list(states)},
                         parameters=start)
        block.initialize(0.0)
        for port, n in block.inputs.items():
            block.u[port] = conv.to_fmu(port, np.zeros(n))
        block.u["thrusts"] = conv.to_fmu("thrusts", T)
        ys = []
        try:
            for k in range(n_steps + 1):
                block.output(k * dt)
                ys.append(conv.from_fmu("state", block.y["state"]))
                if k < n_steps:
                    block.do_step(k * dt, dt)
        finally:
            block.close()
        return np.array(ys)

    lists = f"{label['states']} and {label['initial_states']}"
    hover_T = np.full(4, params.m * params.g / 4.0)
    names = STATE_NAMES
    if initial_states:
        sig = np.array([0.11, -0.12, 0.13, 0.014, -0.015, 0.016, 0.017, -0.018, 0.019, 0.021,
                        -0.022, 0.023])
        y0 = run(sig, hover_T, 0)[0]
        bad = [i for i in range(12) if not np.isclose(y0[i], sig[i], rtol=0, atol=1e-12)]
        if bad:
            pairs = []
            for i in bad[:3]:
                j = int(np.argmin(np.abs(sig - y0[i])))
                src = f"the value set for {names[j]!r}" if np.isclose(sig[j], y0[i], atol=1e-12) \
                    else f"{y0[i]:.4g} (set: {sig[i]:.4g})"
                pairs.append(f"{names[i]!r} reads {src}")
            raise ParameterError(
                f"{lists}: the FMU does not return the initial state it was given ("
                f"{'; '.join(pairs)}); list its variables in hycosim's state order "
                f"{', '.join(names)} in both keys.")
    x_h = _hover_state() if initial_states else run(np.zeros(12), hover_T, 0)[0]
    n_h = int(round(HOVER_TOLERANCE["horizon"] / dt))
    ys = run(x_h, hover_T, n_h)
    dev = ys - x_h
    pos_tol, ang_tol = HOVER_TOLERANCE["position"], HOVER_TOLERANCE["angle"]
    moved = [i for i in range(12) if np.max(np.abs(dev[:, i])) > (pos_tol if i < 3 else ang_tol)
             and i not in (3, 4, 5, 9, 10, 11)]
    if moved:
        worst = max(moved, key=lambda i: np.max(np.abs(dev[:, i])))
        T_h = n_h * dt
        if moved == [2]:
            az = 2.0 * dev[-1, 2] / T_h ** 2
            m_fmu = params.m * params.g / (params.g + az) if params.g + az > 0 else float("inf")
            raise ParameterError(
                f"{label['mass']}: fed the hover thrust m g / 4 = {hover_T[0]:.4g} N per rotor "
                f"for "
                f"m = {params.m:g} kg, the FMU accelerates vertically at {az:+.3g} m/s^2 (z moves "
                f"{dev[-1, 2]:+.3g} m in {T_h:g} s), as a mass of about {m_fmu:.3g} kg would; set "
                f"the [plant] parameters to the FMU's, or pass them to it with "
                f"`plant.fmu_parameters`.")
        raise ParameterError(
            f"{lists}: at hover thrust from a hover state the FMU's "
            f"{', '.join(repr(names[i]) for i in moved)} move (by up to "
            f"{np.max(np.abs(dev[:, worst])):.3g} in {T_h:g} s) although hovering at any yaw "
            f"is an equilibrium; the state lists are probably not in hycosim's order "
            f"{', '.join(names)}.")
    # Axis probe: a torque of 5 % of the hover-thrust lever per axis for 0.1 s.
    U = _unmix_matrix(params)
    n_a = max(1, int(round(0.1 / dt)))
    for axis in range(3):
        w = np.zeros(4)
        w[0] = params.m * params.g
        w[1 + axis] = 0.05 * hover_T[0] * (params.l if axis < 2 else 4 * params.C)
        rates = run(x_h, U @ w, n_a)[-1, 9:12] - x_h[9:12]
        big = int(np.argmax(np.abs(rates)))
        if big != axis or rates[axis] <= 0:
            how = f"the wrong way about {names[9 + big]!r}" if big == axis else \
                f"mostly about {names[9 + big]!r}, not {names[9 + axis]!r}"
            raise ParameterError(
                f"{label['thrusts']}: a positive {('roll', 'pitch', 'yaw')[axis]} torque "
                f"(through the inverse mixer) turned the FMU {how} ({rates[big]:+.3g} "
                f"rad/s); list the thrust inputs in hycosim's rotor order (tau1 = "
                f"l (T4 - T2), tau2 = l (T1 - T3), tau3 = C (T2 + T4 - T1 - T3)) and the "
                f"angles as {', '.join(names[6:9])}.")


class FMUFleet(Block):
    """N quadrotor FMUs behind the fleet's ports, so an FMU plant swaps in for
    :class:`~components.quadrotor.plant.QuadrotorFleet`.

    Ports per agent ``i``: inputs ``f_t{i}`` (1), ``torque{i}`` (3), ``noise{i}`` (3),
    ``disturbance{i}`` (3); output ``state{i}`` (12). The commanded wrench is turned
    back into rotor thrusts by the inverse of eqs. (6)-(9) (the mixer upstream has
    already saturated it and applied faults).

    Parameters
    ----------
    path : the FMU.
    n_agents : int
    params : QuadrotorParams (for the inverse mixer and the FMU's parameters, when mapped).
    x0 : (N, 12) initial states.
    thrusts, states : variable names of the 4 rotor thrust inputs and the 12 state outputs.
    noise, disturbance : names of the 3 noise / 3 disturbance inputs, or empty when the FMU
        has none (then those inputs must stay zero).
    initial_states : names of 12 parameters that set the initial state, or empty.
    parameters : extra start values.
    units : mapping of FMU variable name -> unit, optional
        The unit a variable really exchanges where its declaration is wrong. Every
        mapped variable whose unit differs from hycosim's is converted on the way in
        and out (and so are the start values of ``initial_states`` and of parameters
        named like :class:`QuadrotorParams`'), or refused when no conversion exists
        (:func:`check_fmu_units`).
    """

    def __init__(self, name: str, path, n_agents: int, params, x0, *,
                 thrusts=("T1", "T2", "T3", "T4"),
                 states=STATE_NAMES,
                 noise=("n1", "n2", "n3"), disturbance=("d1", "d2", "d3"),
                 initial_states=("x0", "y0", "z0", "vx0", "vy0", "vz0", "phi0", "theta0",
                                 "psi0", "dphi0", "dtheta0", "dpsi0"),
                 parameters: Mapping[str, float] | None = None, array_ports: bool = False,
                 units: Mapping[str, str] | None = None):
        n = positive_int("n_agents", n_agents)
        self.array_ports = bool(array_ports)
        super().__init__(name, *fleet_ports(n, self.array_ports))
        x0 = as_array("x0", x0, (n, 12))
        if len(thrusts) != 4 or len(states) != 12:
            raise ParameterError(f"`thrusts` needs 4 names and `states` 12; got {len(thrusts)} "
                                 f"and {len(states)}.")
        mapping = {"thrusts": list(thrusts)}
        if noise:
            mapping["noise"] = list(noise)
        if disturbance:
            mapping["disturbance"] = list(disturbance)
        self._conv = _unit_map(path, {"states": list(states), **mapping}, initial_states,
                               list(parameters or {}), units)
        self.units = []
        for i in range(n):
            start = dict(parameters or {})
            if initial_states:
                start.update(zip(initial_states, x0[i].tolist(), strict=True))
            elif np.any(x0[i]):
                raise ParameterError("`initial_states` is empty but the agents start away from "
                                     "the origin; map the FMU's initial-state parameters.")
            self.units.append(FMUBlock(f"{name}_{i}", path, inputs=mapping,
                                       outputs={"state": list(states)},
                                       parameters=self._conv.start(start)))
        self._U = _unmix_matrix(params)
        self._has_noise, self._has_dist = bool(noise), bool(disturbance)
        self.n = n

    def initialize(self, t0: float) -> None:
        for u in self.units:
            u.initialize(t0)

    def _port(self, name: str, i: int) -> np.ndarray:
        return self.u[name][i] if self.array_ports else self.u[f"{name}{i}"]

    def output(self, t: float) -> None:
        for u in self.units:
            u.output(t)
        c = self._conv.from_fmu
        if self.array_ports:
            self.y["state"] = c("state", np.array([u.y["state"] for u in self.units]))
        else:
            for i, u in enumerate(self.units):
                self.y[f"state{i}"] = c("state", u.y["state"])

    def do_step(self, t: float, h: float) -> None:
        w = np.empty(4)
        for i, unit in enumerate(self.units):
            w[0] = self._port("f_t", i)[0]
            w[1:] = self._port("torque", i)
            c = self._conv.to_fmu
            unit.u["thrusts"] = c("thrusts", self._U @ w)
            if self._has_noise:
                unit.u["noise"] = c("noise", self._port("noise", i))
            if self._has_dist:
                unit.u["disturbance"] = c("disturbance", self._port("disturbance", i))
            unit.do_step(t, h)

    @property
    def supports_rollback(self) -> bool:
        return all(u.supports_rollback for u in self.units)

    def get_state(self):
        return [u.get_state() for u in self.units]

    def set_state(self, state) -> None:
        for u, s in zip(self.units, state, strict=True):
            u.set_state(s)

    def close(self) -> None:
        for u in self.units:
            u.close()
