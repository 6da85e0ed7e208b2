"""The quadrotor of the paper: rigid-body model (12)-(17), rotor mixer (6)-(9).

State order ``[x, y, z, vx, vy, vz, phi, theta, psi, dphi, dtheta, dpsi]``.
As in the paper, the Euler-angle rates are taken as the body rates (the
model (15)-(17) is written in the angles directly).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
from hycosim.automaton.block import Block
from hycosim.automaton.exceptions import ParameterError, SimulationError
from hycosim.automaton.integrate import rk4
from hycosim.automaton.native import (
    Buffers,
    Frozen,
    Library,
    Signature,
    Twin,
    accelerate,
    agree,
    register,
)
from hycosim.automaton.validate import as_array, positive_int

from .constants import DEFAULTS, STATE_NAMES
from .native import SOURCE_DIR

__all__ = ["STATE_NAMES", "QuadrotorParams", "dynamics", "fleet_dynamics", "mix", "unmix",
           "mixer_matrix", "torque_bounds", "QuadrotorPlant", "QuadrotorFleet", "hover_thrust",
           "FleetRK4", "FleetTwin", "LIBRARY"]



@dataclass(frozen=True)
class QuadrotorParams:
    """Physical parameters of one quadrotor.

    Defaults: the PX4 x500 Gazebo model, written (with their provenance) in
    :data:`components.quadrotor.constants.PARAMETERS`: m = 2.0 kg (also the
    paper's mass), inertia 0.021667 / 0.021667 / 0.040 kg m^2, arm 0.246 m,
    C = 0.016 m, 8.55 N per rotor.

    Parameters
    ----------
    m : float       mass, kg
    Ixx, Iyy, Izz : float   principal inertias, kg m^2
    l : float       arm length (rotor to centre), m
    C : float       yaw moment per unit thrust, m
    t_max : float   maximum thrust per rotor, N (must exceed m g / 4)
    g : float       gravity, m/s^2
    """

    m: float = DEFAULTS["m"]
    Ixx: float = DEFAULTS["Ixx"]
    Iyy: float = DEFAULTS["Iyy"]
    Izz: float = DEFAULTS["Izz"]
    l: float = DEFAULTS["l"]
    C: float = DEFAULTS["C"]
    t_max: float = DEFAULTS["t_max"]
    g: float = DEFAULTS["g"]

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v) \
                    or v <= 0:
                raise ParameterError(f"`{f.name}` must be a positive number; got {v!r}.")
        if 4.0 * self.t_max <= self.m * self.g:
            raise ParameterError(f"`t_max` must exceed m*g/4 = {self.m * self.g / 4:.4g} N so the "
                                 f"rotors can hover (4 t_max > m g); got {self.t_max!r}.")

    @property
    def inertia(self) -> np.ndarray:
        return np.array([self.Ixx, self.Iyy, self.Izz])

    def replace(self, **changes) -> "QuadrotorParams":
        """A copy with some fields changed (unknown names raise)."""
        from hycosim.automaton.validate import check_keywords

        check_keywords("QuadrotorParams", changes, [f.name for f in fields(self)])
        return QuadrotorParams(**{**{f.name: getattr(self, f.name) for f in fields(self)},
                                  **changes})


def hover_thrust(params: QuadrotorParams) -> float:
    """Total thrust that balances gravity, N."""
    return params.m * params.g


def fleet_dynamics(x: np.ndarray, f_t: np.ndarray | float, torque: np.ndarray,
                   params: QuadrotorParams, noise: np.ndarray | None = None,
                   disturbance: np.ndarray | None = None) -> np.ndarray:
    """Eqs. (12)-(17) for states of shape (..., 12) (one agent or a fleet).

    ``f_t`` (...,), ``torque``, ``noise`` (attitude accelerations n1..n3, eqs.
    15-17) and ``disturbance`` (translational accelerations) (..., 3).
    """
    ang = x[..., 6:9]
    c, s = np.cos(ang), np.sin(ang)  # one call each for all agents and axes
    cph, cth, cps = c[..., 0], c[..., 1], c[..., 2]
    sph, sth, sps = s[..., 0], s[..., 1], s[..., 2]
    p, q, r = x[..., 9], x[..., 10], x[..., 11]
    a = f_t / params.m
    Ix, Iy, Iz = params.Ixx, params.Iyy, params.Izz
    dx = np.empty_like(x)
    dx[..., 0:3] = x[..., 3:6]
    sth_cph_a = sth * cph * a
    sph_a = sph * a
    dx[..., 3] = cps * sth_cph_a + sps * sph_a
    dx[..., 4] = sps * sth_cph_a - cps * sph_a
    dx[..., 5] = cth * cph * a - params.g
    dx[..., 6:9] = x[..., 9:12]
    dx[..., 9] = (torque[..., 0] + (Iy - Iz) * q * r) / Ix
    dx[..., 10] = (torque[..., 1] + (Iz - Ix) * p * r) / Iy
    dx[..., 11] = (torque[..., 2] + (Ix - Iy) * q * p) / Iz
    if noise is not None:
        dx[..., 9:12] += noise
    if disturbance is not None:
        dx[..., 3:6] += disturbance
    return dx


def dynamics(state, f_t: float, torque, params: QuadrotorParams) -> np.ndarray:
    """d(state)/dt of one quadrotor by eqs. (12)-(17) with zero noise, shape (12,)."""
    x = as_array("state", state, (12,))
    tau = as_array("torque", torque, (3,))
    return fleet_dynamics(x, float(f_t), tau, params)


def mixer_matrix(params: QuadrotorParams) -> np.ndarray:
    """M with ``[F_T, tau1, tau2, tau3] = M @ [T1, T2, T3, T4]`` (eqs. 6-9)."""
    l, C = params.l, params.C
    return np.array([[1.0, 1.0, 1.0, 1.0],
                     [0.0, -l, 0.0, l],
                     [l, 0.0, -l, 0.0],
                     [-C, C, -C, C]])


def mix(thrusts, params: QuadrotorParams) -> tuple[float, np.ndarray]:
    """Rotor thrusts (4,) -> ``(f_t, torque (3,))`` by eqs. (6)-(9)."""
    T = as_array("thrusts", thrusts, (4,))
    w = mixer_matrix(params) @ T
    return float(w[0]), w[1:]


def _unmix_matrix(params: QuadrotorParams) -> np.ndarray:
    l, C = params.l, params.C
    # Closed-form inverse of mixer_matrix (exact, no linear solve).
    return np.array([[0.25, 0.0, 0.5 / l, -0.25 / C],
                     [0.25, -0.5 / l, 0.0, 0.25 / C],
                     [0.25, 0.0, -0.5 / l, -0.25 / C],
                     [0.25, 0.5 / l, 0.0, 0.25 / C]])


def unmix(f_t: float, torque, params: QuadrotorParams) -> np.ndarray:
    """Inverse of :func:`mix`: ``(f_t, torque)`` -> rotor thrusts (4,)."""
    tau = as_array("torque", torque, (3,))
    return _unmix_matrix(params) @ np.array([float(f_t), *tau])


def torque_bounds(params: QuadrotorParams, thrust_range: tuple[float, float] = (0.5, 1.2),
                  yaw_share: float = 0.2) -> np.ndarray:
    """Symmetric torque bounds (3,) that keep every rotor in [0, t_max].

    For total thrust in ``thrust_range`` times hover thrust, the per-rotor
    margin is ``min(t_max - F_max/4, F_min/4)``; a torque ``tau`` moves a
    rotor by ``|tau_{1,2}|/(2l) + |tau_3|/(4C)``, so giving the yaw the share
    ``yaw_share`` of the margin makes any torque inside the bounds realisable
    without rotor saturation.
    """
    f_min, f_max = (r * hover_thrust(params) for r in thrust_range)
    margin = min(params.t_max - f_max / 4.0, f_min / 4.0)
    if margin <= 0:
        raise ParameterError(f"`thrust_range` {thrust_range} leaves no rotor margin for torques "
                             f"with t_max = {params.t_max} N.")
    rp = 2.0 * params.l * (1.0 - yaw_share) * margin
    return np.array([rp, rp, 4.0 * params.C * yaw_share * margin])


class QuadrotorPlant(Block):
    """One quadrotor, eqs. (12)-(17), RK4 with ``substeps`` sub-steps per step.

    Inputs ``f_t`` (1), ``torque`` (3), and with ``disturbance_inputs``
    ``noise`` (3, attitude accelerations n1..n3) and ``disturbance`` (3,
    translational accelerations). Output ``state`` (12).
    """

    def __init__(self, name: str, params: QuadrotorParams | None = None, x0=None, *,
                 substeps: int = 1, disturbance_inputs: bool = True):
        ins = {"f_t": 1, "torque": 3}
        if disturbance_inputs:
            ins.update(noise=3, disturbance=3)
        super().__init__(name, ins, {"state": 12})
        self.params = params or QuadrotorParams()
        self.x0 = np.zeros(12) if x0 is None else as_array("x0", x0, (12,))
        self.substeps = positive_int("substeps", substeps)
        self.x = self.x0.copy()
        self._dist = disturbance_inputs

    def initialize(self, t0: float) -> None:
        self.x = self.x0.copy()

    def output(self, t: float) -> None:
        self.y["state"] = self.x

    def _f(self, t, x, f_t, tau, n, d):
        return fleet_dynamics(x, f_t, tau, self.params, n, d)

    def do_step(self, t: float, h: float) -> None:
        u = self.u
        n, d = (u["noise"], u["disturbance"]) if self._dist else (None, None)
        x = rk4(self._f, t, self.x, h, self.substeps, u["f_t"][0], u["torque"], n, d)
        if not np.isfinite(x).all():
            raise SimulationError(f"plant {self.name!r}: the state became non-finite in the step "
                                  f"from t = {t:.6g} s.", t=t, block=self.name)
        self.x = x

    def get_state(self):
        return self.x.copy()

    def set_state(self, state) -> None:
        self.x = np.array(state, dtype=float)


class FleetRK4:
    """One RK4 step (with ``substeps``) of N agents in numpy: the reference of the compiled
    twin (:class:`FleetTwin`, the quadrotor FMU's C model)."""

    def __init__(self, n: int, params: QuadrotorParams, substeps: int):
        self.n, self.params, self.substeps = n, params, substeps

    def _f(self, t, x, f_t, tau, n, d):
        return fleet_dynamics(x, f_t, tau, self.params, n, d)

    def step(self, x, f_t, tau, noise, dist, t: float, h: float) -> tuple[np.ndarray, bool]:
        """The states (N, 12) after ``h`` from ``x`` with the inputs held, and whether
        any entry is not finite."""
        x = rk4(self._f, t, x, h, self.substeps, f_t, tau, noise, dist)
        return x, not np.isfinite(x).all()


def fleet_ports(n: int, array_ports: bool) -> tuple[dict, dict]:
    """Inputs and outputs of a plant of N agents: (N, k) arrays, or ports per agent."""
    if array_ports:
        return ({"f_t": (n, 1), "torque": (n, 3), "noise": (n, 3), "disturbance": (n, 3)},
                {"state": (n, 12)})
    ins: dict = {}
    for i in range(n):
        ins.update({f"f_t{i}": 1, f"torque{i}": 3, f"noise{i}": 3, f"disturbance{i}": 3})
    return ins, {f"state{i}": 12 for i in range(n)}


class QuadrotorFleet(Block):
    """N quadrotors integrated in one vectorised RK4 call.

    With ``array_ports`` (the fleet diagram) the ports hold every agent:
    inputs ``f_t`` (N, 1), ``torque``, ``noise``, ``disturbance`` (N, 3),
    output ``state`` (N, 12). Otherwise ports per agent ``i``: inputs
    ``f_t{i}`` (1), ``torque{i}`` (3), ``noise{i}`` (3), ``disturbance{i}``
    (3); output ``state{i}`` (12). Agrees with N :class:`QuadrotorPlant` to
    round-off.

    ``kernel='auto'`` steps the fleet with the compiled C model (:class:`FleetTwin`,
    the quadrotor FMU's ``model.c``, blocked over agents) when a C compiler is there, else with
    numpy (:class:`FleetRK4`; ``'numpy'`` forces that; ``'c'`` requires the compiled
    one). ``params`` and ``substeps`` are fixed once built.
    """

    params, substeps = Frozen(), Frozen()

    def __init__(self, name: str, n_agents: int, params: QuadrotorParams | None = None,
                 x0=None, *, substeps: int = 1, array_ports: bool = False,
                 kernel: str = "auto"):
        n = positive_int("n_agents", n_agents)
        self.array_ports = bool(array_ports)
        super().__init__(name, *fleet_ports(n, self.array_ports))
        self.n = n
        self.params = params or QuadrotorParams()
        self.x0 = np.zeros((n, 12)) if x0 is None else as_array("x0", x0, (n, 12))
        self.substeps = positive_int("substeps", substeps)
        self.x = self.x0.copy()
        self._keys = [(f"f_t{i}", f"torque{i}", f"noise{i}", f"disturbance{i}", f"state{i}")
                      for i in range(n)]
        self._f_t = np.zeros(n)
        self._tau, self._noise, self._dist = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
        self._k = accelerate("plant", kernel, FleetRK4(n, self.params, self.substeps))
        self.kernel = "numpy" if isinstance(self._k, FleetRK4) else "c"

    def initialize(self, t0: float) -> None:
        self.x = self.x0.copy()

    def output(self, t: float) -> None:
        y, x = self.y, self.x
        if self.array_ports:
            y["state"] = x
            return
        for i, k in enumerate(self._keys):
            y[k[4]] = x[i]

    def do_step(self, t: float, h: float) -> None:
        u = self.u
        if self.array_ports:
            f_t, tau, noise, dist = u["f_t"][:, 0], u["torque"], u["noise"], u["disturbance"]
        else:
            for i, (kf, kt, kn, kd, _) in enumerate(self._keys):
                self._f_t[i] = u[kf][0]
                self._tau[i] = u[kt]
                self._noise[i] = u[kn]
                self._dist[i] = u[kd]
            f_t, tau, noise, dist = self._f_t, self._tau, self._noise, self._dist
        x, bad = self._k.step(self.x, f_t, tau, noise, dist, t, h)
        if bad:
            self._non_finite(x, t)
        self.x = x

    def _non_finite(self, x: np.ndarray, t: float) -> None:
        """Raise for a state ``x`` that became non-finite in the step from ``t``."""
        agents = np.flatnonzero(~np.isfinite(x).all(axis=1)).tolist()
        raise SimulationError(f"fleet {self.name!r}: the state of agent(s) {agents} became "
                              f"non-finite in the step from t = {t:.6g} s.", t=t,
                              block=self.name,
                              port="state" if self.array_ports else f"state{agents[0]}",
                              index=tuple(int(i) for i in np.argwhere(~np.isfinite(x))[0])
                              if self.array_ports else None)

    def native_plan(self, h: float):
        """The fleet's part in a native step (:mod:`automaton.chain`): its compiled RK4
        step (the fleet layout, compiled kernel only)."""
        if not self.array_ports or not isinstance(self._k, FleetTwin):
            return None
        return self._k.plan(self, h)

    def get_state(self):
        return self.x.copy()

    def set_state(self, state) -> None:
        self.x = np.array(state, dtype=float)


#: The fleet plant's compiled step: the quadrotor's C model, which the quadrotor FMU is
#: built from too (``native/model.c``, eqs. (12)-(17) and the RK4 sub-steps), written in
#: ``plant.c`` operation for operation alike over eight agents at a time (one vectorised
#: loop per line; the attitude's sines and cosines by their series where ``|angle| <= 1``,
#: within an ulp of libm's). At a few agents numpy's per-call cost dominates the
#: plant's step (about 30 array operations per right-hand side, four per RK4 step); one C
#: call does the whole step.
LIBRARY = Library("quadfleet", [Path(__file__).resolve().parent / "plant.c"], [
    Signature("k_fleet_step", """
        int n; int substeps; double h; const double *params; const double *x_in;
        double *x_out; const double *f_t; const double *tau; const double *noise;
        const double *dist"""),
], [SOURCE_DIR / "model.h", SOURCE_DIR / "trig_lanes.h"])


class FleetTwin(Twin):
    """:class:`FleetRK4` in C (the quadrotor FMU's model): the step writes into the other
    of two state buffers, so the state a block read before the step stays as it was."""

    def __init__(self, ref: FleetRK4, lib) -> None:
        super().__init__(ref, lib, LIBRARY)
        n, p = ref.n, ref.params
        b = self._in = Buffers(f_t=(n,), tau=(n, 3), noise=(n, 3), dist=(n, 3),
                               params=np.array([p.m, p.Ixx, p.Iyy, p.Izz, p.l, p.C, p.t_max,
                                                p.g]))
        self._x = (np.zeros((n, 12)), np.zeros((n, 12)))
        self._calls = [self.bind("k_fleet_step", n=n, substeps=ref.substeps, h=0.0,
                                 params=b.params, x_in=self._x[s], x_out=self._x[1 - s],
                                 f_t=b.f_t, tau=b.tau, noise=b.noise, dist=b.dist)
                       for s in (0, 1)]

    def plan(self, blk: QuadrotorFleet, h: float):
        """The native step of ``blk`` (:class:`automaton.chain.Plan`): at phase p its state
        is in buffer s0 ^ p, the step writes the other."""
        from hycosim.automaton.chain import Op, Plan

        b, xs = self._in, self._x
        s0 = 0 if blk.x is xs[0] else 1 if blk.x is xs[1] else None
        if s0 is None:
            xs[0][...] = blk.x
            s0 = 0
        for c in self._calls:
            c.args.h = h

        def bad(code: int, t: float, s: int) -> None:  # the state left the reals
            blk._non_finite(xs[1 - s], t)

        def sync(phase: int) -> None:
            blk.x = blk.y["state"] = xs[s0 ^ phase]

        def handler(s: int):
            return lambda code, t: bad(code, t, s)

        steps = [[Op(self._calls[s0 ^ p], handler=handler(s0 ^ p))] for p in (0, 1)]
        return Plan({"f_t": [b.f_t], "torque": [b.tau], "noise": [b.noise],
                     "disturbance": [b.dist]},
                    tuple({"state": xs[s0 ^ p]} for p in (0, 1)), ([], []), steps, sync=sync)

    def step(self, x, f_t, tau, noise, dist, t, h):
        b, xs = self._in, self._x
        if x is xs[0]:
            s = 0
        elif x is xs[1]:
            s = 1
        else:  # the block's own array (after initialize or set_state)
            xs[0][...] = x
            s = 0
        b.f_t[...] = f_t
        b.tau[...] = tau
        b.noise[...] = noise
        b.dist[...] = dist
        call = self._calls[s]
        call.args.h = h
        return xs[1 - s], call() > 0


def _selftest() -> None:
    """A fresh build against numpy: the fleet plant's RK4 step with noise and
    disturbances."""
    rng = np.random.default_rng(2)
    n = 3
    x0 = rng.normal(0, 0.3, (n, 12))
    agree(lambda k: QuadrotorFleet("p", n, x0=x0, substeps=2, array_ports=True, kernel=k),
          lambda k: {"f_t": rng.uniform(10, 30, (n, 1)), "torque": rng.normal(0, 0.2, (n, 3)),
                     "noise": rng.normal(0, 0.5, (n, 3)),
                     "disturbance": rng.normal(0, 0.5, (n, 3))}, 10, after=lambda b: b.x)


register("plant", LIBRARY, ["k_fleet_step"], "hycosim.components.quadrotor.plant.fleet_dynamics",
         twin=FleetTwin, selftest=_selftest)
