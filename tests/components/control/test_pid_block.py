"""The PID block against python-control: without limits its closed loop with a plant is the
linear loop ``feedback(Pd, Cy) * Cr`` of the zero-order-hold plant and the controller's two
transfer functions; with limits, anti-windup keeps the output inside them and the
overshoot below the wound-up integrator's; N instances equal N single runs."""

from __future__ import annotations

import control
import numpy as np
import pytest
from hycosim.automaton import Diagram, Master, ParameterError, StateSpace, Step
from hycosim.components.control.pid_block import PIDController

H = 0.05
PLANT = control.ss(control.tf([1.0], [1.0, 0.6, 1.0]))  # a lightly damped second order


def _loop(pid: PIDController, plant=PLANT, t_step=H, t_stop=8.0, after=1.0):
    d = Diagram([StateSpace("plant", plant), pid, Step("ref", t_step, after=[after])])
    d.connect("ref.out", "pid.r")
    d.connect("plant.out", "pid.y")
    d.connect("pid.u", "plant.in")
    return Master(d, H).run(t_stop)


def _controller_tfs(kp, ki, kd, b, c, Tf):
    z = control.tf([1.0, 0.0], [1.0], H)
    ad, bd = Tf / (Tf + H), kd / (Tf + H)
    integ = ki * H / (z - 1)
    deriv = bd * (z - 1) / (z - ad)
    return kp * b + integ + c * deriv, kp + integ + deriv  # Cr, Cy: u = Cr r - Cy y


@pytest.mark.parametrize("b, c, Tf", [(1.0, 0.0, 0.02), (0.5, 1.0, 0.1), (0.0, 0.0, 0.0)])
def test_linear_pid_loop_equals_python_controls_discretised_loop(b, c, Tf):
    kp, ki, kd = 2.0, 1.5, 0.6
    tr = _loop(PIDController("pid", kp, ki, kd, period=H, b=b, c=c, Tf=Tf), t_stop=25.0)
    Pd = control.c2d(PLANT, H, method="zoh")
    Cr, Cy = _controller_tfs(kp, ki, kd, b, c, Tf)
    T = control.feedback(Pd, Cy) * Cr
    # the reference steps at t = H: python-control's step from k = 1 on
    k = len(tr.t)
    r = np.r_[0.0, np.ones(k - 1)]
    ref = control.forced_response(T, T=tr.t, U=r)
    assert np.allclose(tr.t, np.arange(k) * H)
    # the same linear recursion, one in hycosim's blocks, one in python-control's algebra
    assert np.max(np.abs(tr["plant.out"][:, 0] - ref.outputs)) < 1e-9
    # and the loop settles on the reference (integral action)
    assert abs(tr["plant.out"][-1, 0] - 1.0) < 0.02


def test_back_calculation_and_clamping_keep_the_output_inside_and_cut_the_overshoot():
    kw = dict(kp=3.0, ki=3.0, kd=0.5, period=H, u_min=-1.2, u_max=1.2)
    over = {}
    for aw in ("back-calculation", "clamping", "none"):
        tr = _loop(PIDController("pid", anti_windup=aw, **kw), t_stop=20.0)
        u, y = tr["pid.u"][:, 0], tr["plant.out"][:, 0]
        assert np.all(u <= 1.2 + 1e-12) and np.all(u >= -1.2 - 1e-12)
        over[aw] = y.max() - 1.0
        assert abs(y[-1] - 1.0) < 0.02, aw
    assert over["back-calculation"] < 0.5 * over["none"], over
    assert over["clamping"] < 0.5 * over["none"], over


def test_instances_equal_their_single_runs():
    """N instances in one block, fed rows of random references and measurements, give each
    row what a lone block fed that row gives (the same arithmetic, row by row)."""
    gains = dict(kp=[2.0, 1.0], ki=[1.0, 0.5], kd=[0.4, 0.0], period=H, u_min=-1.0, u_max=1.0)
    N, steps = 3, 60
    rng = np.random.default_rng(4)
    R, Y = rng.normal(size=(steps, N, 2)), rng.normal(size=(steps, N, 2))
    fleet = PIDController("pid", **gains, instances=N)
    lone = [PIDController(f"pid{i}", **gains) for i in range(N)]
    for b in (fleet, *lone):
        b.initialize(0.0)
    for k in range(steps):
        fleet.u["r"][...], fleet.u["y"][...] = R[k], Y[k]
        fleet.output(k * H)
        for i, b in enumerate(lone):
            b.u["r"][...], b.u["y"][...] = R[k, i], Y[k, i]
            b.output(k * H)
            assert np.array_equal(fleet.y["u"][i], b.y["u"])
            b.do_step(k * H, H)
        fleet.do_step(k * H, H)
    assert fleet.inputs["r"] == (N, 2) and fleet.outputs["u"] == (N, 2)


def test_rollback_restores_the_controller_state():
    pid = PIDController("pid", 1.0, 2.0, 0.3, period=H, u_max=0.5, u_min=-0.5)
    pid.initialize(0.0)
    pid.u["r"][:] = 1.0
    pid.u["y"][:] = 0.2
    pid.output(0.0)
    pid.do_step(0.0, H)
    state = pid.get_state()
    pid.output(H)
    u1 = pid.y["u"].copy()
    pid.do_step(H, H)
    pid.set_state(state)
    pid.output(H)
    assert np.array_equal(pid.y["u"], u1)


@pytest.mark.parametrize("kwargs, match", [
    (dict(kp=1.0, period=0.0), r"`period` must be"),
    (dict(kp=[1.0, 2.0], ki=[1.0, 2.0, 3.0], period=H), r"one size k; got sizes \[2, 3\]"),
    (dict(kp=[1.0, 2.0], axes=3, period=H), r"`kp` must be a scalar or of size axes = 3"),
    (dict(kp=1.0, period=H, anti_windup="reset"), r"`anti_windup` must be one of"),
    (dict(kp=1.0, period=H, u_min=1.0, u_max=1.0), r"`u_min` must be below `u_max`"),
    (dict(kp=1.0, period=H, Tf=-1.0), r"`Tf`"),
    (dict(kp=1.0, period=H, Tt=0.0), r"`Tt`"),
    (dict(kp=1.0, period=H, instances=0), r"`instances`"),
])
def test_bad_parameters_name_themselves(kwargs, match):
    with pytest.raises(ParameterError, match=match):
        PIDController("pid", **kwargs)
