"""The Luenberger observer and the Kalman filter blocks against python-control: the
steady-state gain and covariance are ``control.dlqe``'s, the time-varying filter's tend to
them, an observer-based state-feedback loop's step response is python-control's
``feedback`` of the discretised loop, and the estimation error decays as ``(A - L C)^k``."""

from __future__ import annotations

import control
import numpy as np
import pytest
from hycosim.automaton import Diagram, Gain, Master, ParameterError, StateSpace, Step, Sum
from hycosim.components.control.estimators import KalmanFilter, LuenbergerObserver

DT = 0.1
# a continuous mass-spring-damper with position measured
PLANT = control.ss([[0.0, 1.0], [-2.0, -0.4]], [[0.0], [1.0]], [[1.0, 0.0]], [[0.0]])
PD = control.c2d(PLANT, DT, method="zoh")
A, B, C = (np.asarray(M) for M in (PD.A, PD.B, PD.C))
K = np.asarray(control.dlqr(PD, np.diag([10.0, 1.0]), [[0.1]])[0])  # u = -K x + kr r
KR = 1.0 / float((C @ np.linalg.solve(np.eye(2) - A + B @ K, B))[0, 0])  # unit DC gain


def test_steady_state_kalman_gain_and_covariance_are_dlqes():
    Q, R = np.diag([0.01, 0.1]), np.array([[0.05]])
    kf = KalmanFilter("kf", PLANT, dt=DT, Q=Q, R=R)
    L, P, _ = control.dlqe(A, np.eye(2), C, Q, R)
    assert np.max(np.abs(kf.L_steady - L)) < 1e-10
    assert np.max(np.abs(kf.P_steady - P)) < 1e-10
    # with a noise input G of its own (one force disturbance through B)
    kf = KalmanFilter("kf", PLANT, dt=DT, Q=[[0.2]], R=R, G=B)
    L, P, _ = control.dlqe(A, B, C, [[0.2]], R)
    assert np.max(np.abs(kf.L_steady - L)) < 1e-10
    assert np.max(np.abs(kf.P_steady - P)) < 1e-10


def test_the_time_varying_filter_tends_to_the_steady_state():
    Q, R = np.diag([0.01, 0.1]), np.array([[0.05]])
    kf = KalmanFilter("kf", PLANT, dt=DT, Q=Q, R=R, steady=False, P0=np.eye(2) * 10.0)
    L, P, _ = control.dlqe(A, np.eye(2), C, Q, R)
    kf.initialize(0.0)
    first = kf._gain().copy()
    for _ in range(300):
        gain = kf._gain()
    assert np.max(np.abs(first - L)) > 0.1  # it starts far from the steady state ...
    assert np.max(np.abs(gain - L)) < 1e-9  # ... and ends on it
    assert np.max(np.abs(kf.P - P)) < 1e-9


def _observer_loop(est) -> tuple:
    d = Diagram([StateSpace("plant", PLANT), est, Gain("fb", -K), Gain("ff", [[KR]]),
                 Sum("sum", 1, "++"), Step("ref", DT, after=[1.0])])
    for src, dst in (("ref.out", "ff.in"), ("est.x", "fb.in"), ("fb.out", "sum.in0"),
                     ("ff.out", "sum.in1"), ("sum.out", "plant.in"), ("sum.out", "est.u"),
                     ("plant.out", "est.y")):
        d.connect(src, dst)
    tr = Master(d, DT).run(8.0)
    return tr, est


def _python_control_loop(L: np.ndarray, t: np.ndarray) -> np.ndarray:
    # The controller as python-control sees it: state x_hat, inputs r and y, output u.
    Acl = A - B @ K - L @ C
    Cy = control.ss(Acl, L, -K, 0.0, DT)                  # y -> u
    Cr = control.ss(Acl, B * KR, -K, [[KR]], DT)          # r -> u
    T = control.feedback(PD, Cy, sign=+1) * Cr            # y = (I - Pd Cy)^-1 Pd Cr r
    r = np.r_[0.0, np.ones(len(t) - 1)]
    return control.forced_response(T, T=t, U=r).outputs


@pytest.mark.parametrize("make", [
    lambda: LuenbergerObserver("est", PLANT, dt=DT, poles=[0.5, 0.6]),
    lambda: KalmanFilter("est", PLANT, dt=DT, Q=np.diag([0.01, 0.1]), R=[[0.05]]),
], ids=["luenberger", "kalman"])
def test_observer_loop_step_response_equals_python_controls(make):
    tr, est = _observer_loop(make())
    L = est.L if isinstance(est, LuenbergerObserver) else est.L_steady
    ref = _python_control_loop(L, tr.t)
    assert np.max(np.abs(tr["plant.out"][:, 0] - ref)) < 1e-9
    assert abs(tr["plant.out"][-1, 0] - 1.0) < 1e-3  # the unit DC gain holds


def test_luenberger_places_its_poles_and_its_error_decays_as_a_minus_lc_to_the_k():
    obs = LuenbergerObserver("est", PLANT, dt=DT, poles=[0.5, 0.6])
    assert np.allclose(np.sort(np.linalg.eigvals(A - obs.L @ C).real), [0.5, 0.6], atol=1e-12)
    x0 = np.array([1.0, -0.5])
    d = Diagram([StateSpace("plant", PLANT, x0=x0), obs, Step("u", 0.0, after=[0.3])])
    d.connect("u.out", "plant.in")
    d.connect("u.out", "est.u")
    d.connect("plant.out", "est.y")
    # the plant's state recorded at the samples (C = I would show it; here rebuild it)
    tr = Master(d, DT).run(2.0)
    x = np.zeros((len(tr.t), 2))
    x[0] = x0
    for k in range(1, len(tr.t)):
        x[k] = A @ x[k - 1] + B[:, 0] * 0.3
    err = x - tr["est.x"]
    M = A - obs.L @ C
    expect = np.array([np.linalg.matrix_power(M, k) @ x0 for k in range(len(tr.t))])
    assert np.max(np.abs(err - expect)) < 1e-10


def test_matrices_and_batched_instances_give_the_same_estimates():
    L = LuenbergerObserver("a", PLANT, dt=DT, poles=[0.4, 0.7]).L
    N = 3
    fleet = LuenbergerObserver("f", A=A, B=B, C=C, dt=DT, L=L, instances=N)
    lone = LuenbergerObserver("s", A=A, B=B, C=C, dt=DT, L=L)
    rng = np.random.default_rng(1)
    for b in (fleet, lone):
        b.initialize(0.0)
    Y, U = rng.normal(size=(20, N, 1)), rng.normal(size=(20, N, 1))
    for k in range(20):
        fleet.u["y"][...], fleet.u["u"][...] = Y[k], U[k]
        fleet.do_step(k * DT, DT)
    # instance 2 alone
    for k in range(20):
        lone.u["y"][...], lone.u["u"][...] = Y[k, 2], U[k, 2]
        lone.do_step(k * DT, DT)
    fleet.output(0.0)
    lone.output(0.0)
    assert fleet.outputs["x"] == (N, 2)
    assert np.max(np.abs(fleet.y["x"][2] - lone.y["x"])) < 1e-13


def test_estimators_have_no_feedthrough_and_run_at_their_models_period():
    obs = LuenbergerObserver("est", PLANT, dt=DT, poles=[0.5, 0.6])
    assert not obs.feedthrough and obs.period == DT and obs.design_period == DT
    kf = KalmanFilter("kf", PD, Q=np.eye(2), R=[[1.0]])  # discrete: its own dt
    assert kf.period == DT


@pytest.mark.parametrize("make, match", [
    (lambda: LuenbergerObserver("e", PLANT, poles=[0.5, 0.6]), r"`dt` must be given"),
    (lambda: LuenbergerObserver("e", PD, dt=0.2, poles=[0.5, 0.6]),
     r"`dt` must be the discrete system's own sample time 0.1"),
    (lambda: LuenbergerObserver("e", PLANT, dt=DT), r"exactly one of `L`"),
    (lambda: LuenbergerObserver("e", PLANT, dt=DT, poles=[0.5]), r"`poles` must have n = 2"),
    (lambda: LuenbergerObserver("e", PLANT, dt=DT, L=[[5.0], [50.0]]),
     r"Schur stable; its spectral radius"),
    (lambda: LuenbergerObserver("e", PLANT, A=A, dt=DT, L=[[0.1], [0.1]]), r"either `sys`"),
    (lambda: LuenbergerObserver("e", A=A, B=B, dt=DT, L=[[0.1], [0.1]]),
     r"`A`, `B` and `C` must be given"),
    (lambda: LuenbergerObserver("e", A=A, B=B, C=C, L=[[0.1], [0.1]]), r"`dt` must be given"),
    (lambda: LuenbergerObserver("e", [[1.0]], dt=DT, L=[[0.1]]), r"python-control LTI"),
    (lambda: KalmanFilter("k", PLANT, dt=DT, Q=-np.eye(2), R=[[1.0]]),
     r"`Q` must be positive semidefinite"),
    (lambda: KalmanFilter("k", PLANT, dt=DT, Q=np.eye(2), R=[[0.0]]),
     r"`R` must be positive definite"),
    (lambda: KalmanFilter("k", PLANT, dt=DT, Q=np.eye(3), R=[[1.0]]), r"`Q`"),
])
def test_bad_estimator_parameters_name_themselves(make, match):
    with pytest.raises(ParameterError, match=match):
        make()
