"""LinearMPC and TubeMPC from a python-control system: a continuous StateSpace is
discretised by zero-order hold with the given ``dt`` (the same matrices as
``control.c2d(..., 'zoh')`` and as the exact matrix exponential), a discrete one keeps its
own; the design then equals the one built from the matrices."""

from __future__ import annotations

import control
import numpy as np
import pytest
from hycosim.automaton import ParameterError
from hycosim.components.control.mpc import LinearMPC
from hycosim.components.control.tube import TubeMPC
from scipy.linalg import expm

DT = 0.05
SYS = control.ss([[0.0, 1.0], [-2.0, -0.5]], [[0.0], [1.0]], np.eye(2), np.zeros((2, 1)))
DESIGN = dict(Np=20, Nc=5, Q=np.diag([10.0, 1.0]), R=[[0.1]], u_min=[-2.0], u_max=[2.0],
              du_min=[-0.8], du_max=[0.8])


def _zoh(sys, dt):
    n, m = sys.B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = sys.A * dt, sys.B * dt
    E = expm(M)
    return E[:n, :n], E[:n, n:]


def test_a_continuous_statespace_is_discretised_by_zoh_with_dt():
    mpc = LinearMPC(SYS, dt=DT, **DESIGN)
    Ad, Bd = _zoh(SYS, DT)
    assert np.max(np.abs(mpc.A - Ad)) < 1e-12 and np.max(np.abs(mpc.B - Bd)) < 1e-12
    assert mpc.dt == DT
    ref = LinearMPC(Ad, Bd, dt=DT, **DESIGN)
    x, u = np.array([0.7, -0.2]), np.array([0.1])
    assert np.max(np.abs(mpc.solve(x, u) - ref.solve(x, u))) < 1e-10
    assert LinearMPC.from_lti(SYS, dt=DT, **DESIGN).A.tolist() == mpc.A.tolist()


def test_a_discrete_statespace_and_a_transfer_function_give_their_matrices():
    dsys = control.c2d(SYS, DT, method="zoh")
    mpc = LinearMPC(dsys, **DESIGN)
    assert mpc.dt == DT and np.array_equal(mpc.A, np.asarray(dsys.A))
    tf = control.tf([1.0], [1.0, 0.5, 2.0])
    from_tf = LinearMPC(tf, dt=DT, **{**DESIGN, "Q": np.eye(2)})
    Ad, _ = _zoh(control.ss(tf), DT)
    assert np.max(np.abs(from_tf.A - Ad)) < 1e-12


def test_tube_mpc_from_a_statespace_equals_the_one_from_its_matrices():
    w = np.array([1e-3, 1e-3])
    tube = TubeMPC(SYS, dt=DT, w_bar=w, **DESIGN)
    Ad, Bd = _zoh(SYS, DT)
    ref = TubeMPC(Ad, Bd, dt=DT, w_bar=w, **DESIGN)
    assert np.max(np.abs(tube.K - ref.K)) < 1e-9
    assert np.max(np.abs(tube.kz - ref.kz)) < 1e-9
    assert TubeMPC.from_lti(SYS, dt=DT, w_bar=w, **DESIGN).dt == DT


@pytest.mark.parametrize("make, match", [
    (lambda: LinearMPC(SYS, **DESIGN), r"`dt` must be given to discretise the continuous `A`"),
    (lambda: LinearMPC(control.c2d(SYS, DT), dt=0.1, **DESIGN),
     r"`dt` must be the discrete system's own sample time 0.05"),
    (lambda: LinearMPC(SYS, np.eye(2), dt=DT, **DESIGN), r"`B` must be None when `A` is"),
    (lambda: LinearMPC(np.eye(2), **DESIGN), r"`B` must be given with an array `A`"),
    (lambda: TubeMPC(SYS, w_bar=[0.0, 0.0], **DESIGN), r"`dt` must be given"),
    (lambda: TubeMPC(np.eye(2), w_bar=[0.0, 0.0], **DESIGN), r"`B` must be given"),
    (lambda: LinearMPC(control.ss(SYS.A, SYS.B, SYS.C, SYS.D, True), **DESIGN),
     r"unspecified sample time"),
])
def test_bad_systems_are_refused_by_name(make, match):
    with pytest.raises(ParameterError, match=match):
        make()
