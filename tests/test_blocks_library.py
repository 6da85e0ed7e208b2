"""The routing and conditioning blocks (Mux, Demux, Selector, Saturation, RateTransition,
band-limited white noise) and python-control signal names as trace labels."""

from __future__ import annotations

import control
import numpy as np
import pytest
from hycosim.automaton import (
    BandLimitedWhiteNoise,
    Constant,
    Demux,
    Diagram,
    Mux,
    NonlinearIOBlock,
    ParameterError,
    RateTransition,
    Saturation,
    Selector,
    ShapeError,
    StateSpace,
    Table,
    simulate,
)


def test_mux_demux_and_selector_route_components():
    d = Diagram([Constant("a", [1.0, 2.0]), Constant("b", 3.0), Mux("mux", [2, 1]),
                 Demux("dmx", [1, 2]), Selector("sel", 3, [2, 0, 0])])
    d.connect("a.out", "mux.in0")
    d.connect("b.out", "mux.in1")
    d.connect("mux.out", "dmx.in")
    d.connect("mux.out", "sel.in")
    tr = simulate(d, 0.1, 0.2)
    np.testing.assert_array_equal(tr["mux.out"][-1], [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(tr["dmx.out0"][-1], [1.0])
    np.testing.assert_array_equal(tr["dmx.out1"][-1], [2.0, 3.0])
    np.testing.assert_array_equal(tr["sel.out"][-1], [3.0, 1.0, 1.0])


@pytest.mark.parametrize("make, exc, match", [
    (lambda: Mux("m", []), ParameterError, r"`sizes` must be a non-empty list"),
    (lambda: Demux("m", [2, 0]), ParameterError, r"`sizes\[1\]` must be a positive int"),
    (lambda: Selector("s", 3, [3]), ParameterError, r"`indices` must be a non-empty list of "
                                                     r"ints in \[0, 2\]; got \[3\]"),
    (lambda: Selector("s", 3, [0.5]), ParameterError, r"`indices` must be"),
    (lambda: Saturation("s", 2, [0, 1, 2], 1), ShapeError, r"`lower` and `upper` must be "
                                                           r"scalars or of size 2"),
    (lambda: Saturation("s", 2, 1.0, 0.0), ParameterError, r"`lower` must be <= `upper`"),
    (lambda: BandLimitedWhiteNoise("n", 1, power=-1.0), ParameterError,
     r"`power` must be a number >= 0"),
    (lambda: BandLimitedWhiteNoise("n", 1, period=0.0), ParameterError, r"`period`"),
])
def test_bad_block_arguments_raise(make, exc, match):
    with pytest.raises(exc, match=match):
        make()


def test_saturation_clips_each_component_to_its_bounds():
    d = Diagram([Table("u", [0.0, 1.0], [[-5.0, -5.0], [5.0, 5.0]]),
                 Saturation("sat", 2, [-1.0, -np.inf], [2.0, 0.5])])
    d.connect("u.out", "sat.in")
    tr = simulate(d, 0.01, 1.0)
    u = tr["u.out"]
    np.testing.assert_array_equal(tr["sat.out"][:, 0], np.clip(u[:, 0], -1.0, 2.0))
    np.testing.assert_array_equal(tr["sat.out"][:, 1], np.minimum(u[:, 1], 0.5))


def test_rate_transition_samples_a_fast_signal_and_holds_it():
    d = Diagram([Table("ramp", [0.0, 1.0], [0.0, 1.0]), RateTransition("rt", 1, 0.05)])
    d.connect("ramp.out", "rt.in")
    tr = simulate(d, 0.01, 0.2)
    held = tr["rt.out"][:, 0]
    k = np.arange(len(tr.t))
    np.testing.assert_allclose(held, tr.t[(k // 5) * 5], atol=1e-12)  # the value at 0.05 j


def _noise(period: float, power: float, seconds: float, seed: int = 3) -> np.ndarray:
    tr = simulate(Diagram([BandLimitedWhiteNoise("n", 2, power=power, period=period,
                                                 seed=seed)]), period, seconds)
    return tr["n.out"]


def test_noise_variance_scales_with_the_sample_time_and_its_low_frequency_power_does_not():
    """Samples have variance power / period; the mean over T seconds has variance
    power / T for any period (the PSD height of the white noise approximated)."""
    power, T = 0.5, 1.0
    for period in (0.01, 0.05):
        x = _noise(period, power, 400.0)[:-1]
        n = x.size // 2  # two independent channels
        assert np.var(x) == pytest.approx(power / period, rel=4 * np.sqrt(2 / x.size))
        per_window = int(round(T / period))
        means = x[: x.shape[0] // per_window * per_window].reshape(-1, per_window, 2).mean(1)
        assert np.var(means) == pytest.approx(power / T, rel=4 * np.sqrt(2 / means.size))
        assert abs(np.corrcoef(x[:-1, 0], x[1:, 0])[0, 1]) < 4 / np.sqrt(n)  # white


def test_noise_is_repeatable_by_seed_and_rolls_back():
    np.testing.assert_array_equal(_noise(0.1, 1.0, 5.0), _noise(0.1, 1.0, 5.0))
    assert not np.array_equal(_noise(0.1, 1.0, 5.0), _noise(0.1, 1.0, 5.0, seed=4))
    b = BandLimitedWhiteNoise("n", 1, power=1.0, period=0.1, seed=1)
    b.initialize(0.0)
    b.do_step(0.0, 0.1)
    saved = b.get_state()
    b.do_step(0.1, 0.1)
    first = b.x.copy()
    b.set_state(saved)
    b.do_step(0.1, 0.1)
    np.testing.assert_array_equal(b.x, first)


def test_python_control_signal_names_become_port_and_trace_labels():
    motor = control.ss([[-2.0]], [[2.0]], [[1.0], [2.0]], [[0.0], [0.0]], inputs=["voltage"],
                       outputs=["omega", "torque"], name="motor")
    cart = control.nlsys(lambda t, x, u, p: [x[1], u[0]], lambda t, x, u, p: x, states=2,
                         inputs=["force"], outputs=["pos", "vel"], name="cart")
    plain = control.ss([[-1.0]], [[1.0]], [[1.0]], [[0.0]])  # default names u[0], y[0]
    d = Diagram([Constant("v", 1.0), StateSpace("motor", motor), NonlinearIOBlock("cart", cart),
                 StateSpace("plain", plain)])
    for dst in ("motor.in", "cart.in", "plain.in"):
        d.connect("v.out", dst)
    blocks = d.blocks
    assert blocks["motor"].port_labels == {"in": ["voltage"], "out": ["omega", "torque"]}
    assert blocks["plain"].port_labels == {}
    tr = simulate(d, 0.01, 0.1)
    assert tr.labels["motor.out"] == ["motor.omega", "motor.torque"]
    assert tr.labels["cart.out"] == ["cart.pos", "cart.vel"]
    assert "plain.out" not in tr.labels
    assert tr["motor.out"][-1, 1] == pytest.approx(2 * (1 - np.exp(-0.2)), rel=1e-9)
