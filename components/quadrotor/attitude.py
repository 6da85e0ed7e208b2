"""Attitude controllers of one agent: the primary MPC, the tube-MPC, and the
hybrid controller of Table 1 that switches between them (D6; eqs. 46-47).

Each takes ``state`` (12) and ``attitude_ref`` (3) and gives ``torque`` (3).
The error state is ``xi = [e, e']`` with ``e = Theta - Theta_d`` (eq. 31) and
``e' = Theta' - Theta_d'``, ``Theta_d'`` by a backward difference of the
reference.
"""

from __future__ import annotations

import numpy as np

from automaton.block import Block
from automaton.hybrid import Edge, HybridAutomaton, Mode
from automaton.exceptions import ParameterError
from automaton.validate import as_array, nonnegative_float, positive_float

from ..control.mpc import LinearMPC
from ..control.tube import TubeMPC

__all__ = ["attitude_error_model", "ErrorState", "MPCAttitude", "TubeAttitude", "HybridAttitude", "MODE_CODES"]

def attitude_error_model(inertia, Ts: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation of ``e'' = tau / I`` per axis (D3).

    State ``xi = [e_phi, e_theta, e_psi, de_phi, de_theta, de_psi]``, input tau (3).
    """
    I = as_array("inertia", inertia, (3,))
    if np.any(I <= 0):
        raise ParameterError(f"`inertia` must be positive; got {I.tolist()}.")
    Ts = positive_float("Ts", Ts)
    A = np.block([[np.eye(3), Ts * np.eye(3)], [np.zeros((3, 3)), np.eye(3)]])
    B = np.vstack([np.diag(0.5 * Ts ** 2 / I), np.diag(Ts / I)])
    return A, B


MODE_CODES = {"MPC": 0, "TUBE": 1}


class ErrorState:
    """xi = [e, e'] from the measured state and the attitude reference."""

    def __init__(self, dt: float):
        self.dt = positive_float("dt", dt)
        self.prev_ref: np.ndarray | None = None
        self.xi = np.zeros(6)

    def reset(self) -> None:
        self.prev_ref = None

    def get_state(self):
        return (None if self.prev_ref is None else self.prev_ref.copy(), self.xi.copy())

    def set_state(self, state) -> None:
        prev, xi = state
        self.prev_ref = None if prev is None else prev.copy()
        self.xi = xi.copy()

    def __call__(self, x: np.ndarray, ref: np.ndarray) -> np.ndarray:
        e = x[6:9] - ref
        e[2] = (e[2] + np.pi) % (2 * np.pi) - np.pi  # yaw error wrapped
        dref = np.zeros(3) if self.prev_ref is None else (ref - self.prev_ref) / self.dt
        self.prev_ref = ref.copy()
        self.xi = np.concatenate([e, x[9:12] - dref])
        return self.xi


class _Attitude(Block):
    def __init__(self, name: str, dt: float):
        super().__init__(name, {"state": 12, "attitude_ref": 3}, {"torque": 3, "xi": 6},
                         feedthrough=True, period=dt)
        self.err = ErrorState(dt)
        self.u_prev = np.zeros(3)
        self.solve_us: list[float] = []

    def initialize(self, t0: float) -> None:
        self.err.reset()
        self.u_prev = np.zeros(3)
        self.solve_us = []

    def get_state(self):
        return self.err.get_state(), self.u_prev.copy(), self._solver_state()

    def set_state(self, state) -> None:
        err, u_prev, solver = state
        self.err.set_state(err)
        self.u_prev = u_prev.copy()
        self._set_solver_state(solver)

    def output(self, t: float) -> None:
        xi = self.err(self.u["state"], self.u["attitude_ref"])
        u, stats = self._control(xi)
        self.solve_us.append(stats.time_us)
        self.u_prev = u
        self.y["torque"], self.y["xi"] = u, xi


class MPCAttitude(_Attitude):
    """The primary MPC alone (Table 1, subsystem 1, never switching)."""

    def __init__(self, name: str, mpc: LinearMPC, dt: float):
        super().__init__(name, dt)
        self.mpc = mpc

    @property
    def fallbacks(self) -> int:
        return self.mpc.fallbacks

    def _solver_state(self):
        return self.mpc.plan.copy()

    def _set_solver_state(self, plan) -> None:
        self.mpc._plan = plan.copy()

    def _control(self, xi):
        return self.mpc._solve(xi, self.u_prev), self.mpc.stats


class TubeAttitude(_Attitude):
    """The tube-MPC alone (Table 1, subsystem 2, never switching)."""

    def __init__(self, name: str, tube: TubeMPC, dt: float):
        super().__init__(name, dt)
        self.tube = tube
        self._started = False

    @property
    def fallbacks(self) -> int:
        return self.tube.nominal.fallbacks

    def _solver_state(self):
        return self.tube.get_state(), self._started

    def _set_solver_state(self, state) -> None:
        tube, self._started = state
        self.tube.set_state(tube)

    def initialize(self, t0: float) -> None:
        super().initialize(t0)
        self._started = False

    def _control(self, xi):
        if not self._started:
            self.tube.start(xi, self.u_prev)
            self._started = True
        return self.tube.solve(xi, self.u_prev), self.tube.stats


class HybridAttitude(HybridAutomaton):
    """The per-agent hybrid controller H = (Q, X, U, Y, Init) of eqs. (46)-(47).

    Q = {MPC, TUBE}; the guard is S = ||e_Theta||_inf - eps; MPC -> TUBE when
    S > hysteresis, TUBE -> MPC when S < -hysteresis, each after ``dwell``
    seconds in the mode (``hysteresis = dwell = 0`` is the paper's exact
    switching). MPC: u = v (the primary MPC). TUBE: u = v + K (xi - z), K =
    -[Kp Kd] (Table 1, eq. 45). Resets: MPC -> TUBE sets z := xi and the
    nominal input to the last applied one; TUBE -> MPC drops z.

    Inputs ``state`` (12), ``attitude_ref`` (3); outputs ``torque`` (3), ``xi`` (6),
    ``guard`` (1, the value of S).
    """

    def __init__(self, name: str, mpc: LinearMPC, tube: TubeMPC, dt: float, *,
                 eps: float = 0.02, hysteresis: float = 0.005, dwell: float = 0.5):
        self.eps = positive_float("eps", eps)
        self.mpc, self.tube = mpc, tube
        self.err = ErrorState(dt)
        self.u_prev = np.zeros(3)
        self.solve_us: list[float] = []
        self._xi_t: float | None = None
        modes = [Mode("MPC", output=self._law(mpc._solve, mpc)),
                 Mode("TUBE", output=self._law(tube.solve, tube))]
        hysteresis = nonnegative_float("hysteresis", hysteresis)
        edges = [Edge("MPC", "TUBE", self._guard, +1, reset=self._to_tube,
                      hysteresis=hysteresis, dwell=dwell, name="mpc_to_tube"),
                 Edge("TUBE", "MPC", self._guard, -1, hysteresis=hysteresis, dwell=dwell,
                      name="tube_to_mpc")]
        super().__init__(name, modes, edges, "MPC", inputs={"state": 12, "attitude_ref": 3},
                         outputs={"torque": 3, "xi": 6, "guard": 1}, feedthrough=True,
                         period=dt)

    @property
    def fallbacks(self) -> int:
        return self.mpc.fallbacks + self.tube.nominal.fallbacks

    def _xi(self, t: float, u) -> np.ndarray:
        if self._xi_t != t:  # once per communication point
            self.err(u["state"], u["attitude_ref"])
            self._xi_t = t
        return self.err.xi

    def _guard(self, t, x, u) -> float:
        return float(np.abs(self._xi(t, u)[:3]).max()) - self.eps

    def _law(self, solve, solver):
        """Table 1's control law of one mode: u = v (MPC) or u = v + K (xi - z) (TUBE)."""
        def output(t, x, u):
            xi = self._xi(t, u)
            tau = solve(xi, self.u_prev)
            self.solve_us.append(solver.stats.time_us)
            self.u_prev = tau
            return {"torque": tau, "xi": xi, "guard": np.array([np.abs(xi[:3]).max() - self.eps])}
        return output

    def _to_tube(self, t, x, u):
        self.tube.start(self._xi(t, u), self.u_prev)
        return x

    def initialize(self, t0: float) -> None:
        super().initialize(t0)  # its guard check runs before the inputs are wired: forget it
        self.err.reset()
        self.u_prev, self.solve_us, self._xi_t = np.zeros(3), [], None

    def get_state(self):
        return (super().get_state(), self.err.get_state(), self.u_prev.copy(), self._xi_t,
                self.mpc.plan.copy(), self.tube.get_state())

    def set_state(self, state) -> None:
        base, err, u_prev, xi_t, plan, tube = state
        super().set_state(base)
        self.err.set_state(err)
        self.u_prev, self._xi_t = u_prev.copy(), xi_t
        self.mpc._plan = plan.copy()
        self.tube.set_state(tube)
