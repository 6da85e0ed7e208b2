"""The quadrotor's attitude loop on the generic controllers (D6; eqs. 46-47).

The error state is ``xi = [e, e']`` with ``e = Theta - Theta_d`` (eq. 31) and
``e' = Theta' - Theta_d'``, ``Theta_d'`` by a backward difference of the
reference; :class:`AttitudeError` computes it, and the controllers of
:mod:`components.control.blocks` regulate it to 0 with the exact
zero-order-hold model of :func:`attitude_error_model`. The hybrid controller
of Table 1 is :func:`attitude_switch`: a switching controller over the
primary MPC and the tube-MPC on the guard S = ||e_Theta||_inf - eps. All of
them serve one agent (vector ports) or N agents at once ((N, k) ports).
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np
from hycosim.automaton.block import Block
from hycosim.automaton.exceptions import ParameterError
from hycosim.automaton.family import InfNormGuard
from hycosim.automaton.hybrid import Edge
from hycosim.automaton.native import Buffers, Library, Signature, Twin, accelerate, agree, register
from hycosim.automaton.validate import as_array, nonnegative_float, positive_float, positive_int

from ..control.blocks import MPCController, SwitchingController, TubeController
from ..control.mpc import LinearMPC
from ..control.tube import TubeMPC
from ..native import MATH_H

__all__ = ["attitude_error_model", "ErrorKernel", "ErrorTwin", "AttitudeError", "attitude_switch",
           "MODE_CODES", "LIBRARY"]

#: Mode index of the hybrid attitude controller in traces.
MODE_CODES = {"MPC": 0, "TUBE": 1}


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


class ErrorKernel:
    """The error ``xi`` of N agents in numpy, with its state (the last reference and
    whether there was one): the reference of its compiled twin
    (:class:`ErrorTwin`)."""

    def __init__(self, N: int, dt: float):
        self.N, self.dt = N, dt
        self.prev_ref = np.zeros((N, 3))  # written in place (the twin reads it by address)
        self.started = False

    def output(self, state, ref) -> np.ndarray:
        """``xi`` (N, 6) from the ``state`` (N, 12) and the attitude reference (N, 3)."""
        X, ref = state.reshape(self.N, 12), ref.reshape(self.N, 3)
        xi = np.empty((self.N, 6))
        e = xi[:, :3]
        np.subtract(X[:, 6:9], ref, out=e)
        e[:, 2] = (e[:, 2] + np.pi) % (2 * np.pi) - np.pi  # yaw error wrapped
        if self.started:
            xi[:, 3:] = X[:, 9:12] - (ref - self.prev_ref) / self.dt
        else:
            xi[:, 3:] = X[:, 9:12]
        self.prev_ref[:] = ref
        self.started = True
        return xi


class AttitudeError(Block):
    """``xi = [e, e']`` from the measured state and the attitude reference.

    Inputs ``state`` (12) and ``attitude_ref`` (3), output ``xi`` (6); with
    ``instances = N`` the ports are (N, 12), (N, 3) and (N, 6). The yaw error
    is wrapped to [-pi, pi); ``Theta_d'`` is the backward difference of the
    reference over ``dt`` (0 at the first sample). ``kernel`` ('auto', 'c',
    'numpy') chooses the compiled kernel (:class:`ErrorTwin`) or numpy
    (:class:`ErrorKernel`).
    """

    def __init__(self, name: str, dt: float, *, instances: int | None = None,
                 kernel: str = "auto"):
        self.N = 1 if instances is None else positive_int("instances", instances)

        def port(k):
            return k if instances is None else (self.N, k)

        dt = positive_float("dt", dt)
        super().__init__(name, {"state": port(12), "attitude_ref": port(3)}, {"xi": port(6)},
                         feedthrough=True, period=dt)
        self.batched = instances is not None
        self._k = accelerate("attitude_error", kernel, ErrorKernel(self.N, dt))

    @property
    def dt(self) -> float:
        """The sample time of the backward difference (fixed when built)."""
        return self._k.dt

    def initialize(self, t0: float) -> None:
        self._k.started = False

    def output(self, t: float) -> None:
        xi = self._k.output(self.u["state"], self.u["attitude_ref"])
        self.y["xi"] = xi if self.batched else xi[0]

    def native_plan(self, h: float):
        """The error's part in a native step (:mod:`automaton.chain`): its compiled call
        (a fleet block, compiled kernel only, from its second sample on)."""
        if not self.batched or not isinstance(self._k, ErrorTwin) or not self._k.started:
            return None
        return self._k.plan(self)

    def get_state(self):
        return self._k.prev_ref.copy(), self._k.started

    def set_state(self, state) -> None:
        prev, self._k.started = state
        self._k.prev_ref[:] = prev


def attitude_switch(name: str, mpc: LinearMPC | Sequence[LinearMPC],
                    tube: TubeMPC | Sequence[TubeMPC], dt: float, *, eps,
                    hysteresis=0.0, dwell=0.0, dwell_edges="both",
                    instances: int | None = None, kernel: str = "auto",
                    groups: Sequence[int] | None = None) -> SwitchingController:
    """The hybrid attitude controller H = (Q, X, U, Y, Init) of eqs. (46)-(47).

    Q = {MPC, TUBE}; the guard is S = ||e_Theta||_inf - eps on the input
    ``x`` = xi; MPC -> TUBE when S > hysteresis, TUBE -> MPC when S <
    -hysteresis, each after ``dwell`` seconds in the mode (``hysteresis =
    dwell = 0`` is the paper's exact switching); ``dwell_edges = "to-mpc"``
    keeps the dwell on TUBE -> MPC only (MPC -> TUBE as soon as the guard
    fires). MPC: u = v (the primary
    MPC). TUBE: u = v + K (xi - z), K = -[Kp Kd] (Table 1, eq. 45). Entering
    TUBE sets z := xi and the nominal input to the last applied one; the
    rate bound holds across switches (bumpless transfer). ``kernel`` chooses the
    compiled or numpy path of the switch and both controllers.

    With ``groups`` (tuning groups in one fleet: the instances of each, in order) ``mpc``
    and ``tube`` hold one design per group and ``eps``, ``hysteresis``, ``dwell`` and
    ``dwell_edges`` one value per group (or one for all); each group's instances switch
    exactly as a switch of that group's tuning alone would switch them.
    """
    G = 1 if groups is None else len(groups)

    def per_group(what: str, v, check) -> list:
        vals = [v] * G if isinstance(v, str) or np.ndim(v) == 0 else list(v)
        if len(vals) != G:
            raise ParameterError(f"`{what}` must be one value or one per tuning group ({G}); "
                                 f"got {len(vals)}.")
        return [check(what, x) for x in vals]

    def edges_value(what: str, x):
        if x not in ("both", "to-mpc"):
            raise ParameterError(f"`{what}` must be 'both' or 'to-mpc'; got {x!r}.")
        return x

    eps_g = per_group("eps", eps, positive_float)
    hyst_g = per_group("hysteresis", hysteresis, nonnegative_float)
    dwell_g = per_group("dwell", dwell, nonnegative_float)
    edges_g = per_group("dwell_edges", dwell_edges, edges_value)
    first = [d if e == "both" else 0.0 for d, e in zip(dwell_g, edges_g, strict=True)]

    def per_instance(vals: list):  # one number for one group, else one per instance
        return vals[0] if groups is None else np.repeat(np.array(vals, dtype=float), groups)

    guard = InfNormGuard("x", (0, 3), per_instance(eps_g))  # S = ||e_Theta||_inf - eps
    ctrls = {"MPC": MPCController(f"{name}_mpc", mpc, instances=instances, period=dt,
                                  kernel=kernel, groups=groups),
             "TUBE": TubeController(f"{name}_tube", tube, instances=instances, period=dt,
                                    kernel=kernel, groups=groups)}
    edges = [Edge("MPC", "TUBE", guard, +1, hysteresis=per_instance(hyst_g),
                  dwell=per_instance(first), name="mpc_to_tube"),
             Edge("TUBE", "MPC", guard, -1, hysteresis=per_instance(hyst_g),
                  dwell=per_instance(dwell_g), name="tube_to_mpc")]
    sw = SwitchingController(name, ctrls, edges, "MPC", kernel=kernel)
    sw.eps = eps_g[0] if groups is None else guard.offset  # type: ignore[assignment]
    return sw


#: The compiled attitude error (``attitude.c``).
LIBRARY = Library("attitude_error", [Path(__file__).resolve().parent / "attitude.c"], [
    Signature("k_attitude_error", """
        int N; int started; double dt; const double *state; const double *ref;
        double *prev_ref; double *xi"""),
], [MATH_H])


class ErrorTwin(Twin):
    """:class:`ErrorKernel` in C (its state is the reference's: ``prev_ref`` by address,
    ``started``)."""

    def __init__(self, ref: ErrorKernel, lib) -> None:
        super().__init__(ref, lib, LIBRARY)
        N = ref.N
        b = self._in = Buffers(state=(N, 12), ref=(N, 3))
        self._out = (np.zeros((N, 6)), np.zeros((N, 6)))
        self._calls = [self.bind(
            "k_attitude_error", N=N, started=1, dt=ref.dt, state=b.state, ref=b.ref,
            prev_ref=ref.prev_ref, xi=xi) for xi in self._out]
        self._flip = 0

    @property
    def started(self) -> bool:
        return self.reference.started

    @started.setter
    def started(self, value: bool) -> None:
        self.reference.started = value

    def plan(self, blk: AttitudeError):
        """The native step of ``blk`` (:class:`automaton.chain.Plan`): ``xi`` in buffer
        f0 ^ 1 ^ p at phase p."""
        from hycosim.automaton.chain import Op, Plan

        b, f0 = self._in, self._flip

        def sync(phase: int) -> None:
            self._flip = f0 ^ 1 ^ phase
            blk.y["xi"] = self._out[self._flip]

        return Plan({"state": [b.state], "attitude_ref": [b.ref]},
                    tuple({"xi": self._out[f0 ^ 1 ^ p]} for p in (0, 1)),
                    tuple([Op(self._calls[f0 ^ 1 ^ p])] for p in (0, 1)), sync=sync)

    def output(self, state, ref):
        b, k = self._in, self.reference
        self._flip ^= 1
        call = self._calls[self._flip]
        b.state[...] = state
        b.ref[...] = ref
        if k.started:
            call()  # also stores ref into prev_ref
        else:  # no backward difference at the first sample
            call.args.started = 0
            call()
            call.args.started = 1
            k.started = True
        return self._out[self._flip]


def _selftest() -> None:
    """A fresh build against numpy: yaw errors that wrap both ways, the first sample."""
    rng = np.random.default_rng(1)
    n = 4

    def state():
        x = rng.normal(0, 0.5, (n, 12))
        x[:, 8] = rng.uniform(-3 * np.pi, 3 * np.pi, n)
        return x

    agree(lambda k: AttitudeError("e", 0.01, instances=n, kernel=k),
          lambda k: {"state": state(), "attitude_ref": rng.normal(0, 1.0, (n, 3))}, 5)


register("attitude_error", LIBRARY, ["k_attitude_error"],
         "hycosim.components.quadrotor.attitude.ErrorKernel", twin=ErrorTwin, selftest=_selftest)
