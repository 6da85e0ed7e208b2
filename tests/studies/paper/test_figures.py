"""The figures' axis choice (studies.figures.axis_scale, set_scales), the bounds drawn
beside a signal (bound_lines) and the study's frontier figure on a synthetic table: a
narrow range gets a linear axis, a wide one a log axis; the seeds used are in the title."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hycosim.automaton.exceptions import ParameterError
from hycosim.studies import figures as F
from hycosim.studies.paper import figures as PF
from hycosim.studies.paper import plan


@pytest.mark.parametrize("values, scale", [
    ([1.00, 1.01], "linear"),                 # a 1 % range: a log axis would show one tick
    ([0.0840, 0.0843], "linear"),
    ([1e-3, 1e-2], "linear"),                 # a decade is still linear (ratio 10 < 20)
    ([1e-3, 2e-2], "log"),                    # ratio 20: log
    ([1e-4, 3e-2], "log"),
    ([0.0, 1e-3, 5.0], "linear"),             # zero cannot sit on a log axis
    ([-1.0, 1e3], "linear"),
    ([math.nan, 1.0, math.inf, 1.5], "linear"),  # non-finite values are ignored
    ([math.nan, 1e-4, 1.0], "log"),
    ([], "linear"),
    ([[1e-5, 1e-4], [1e-3, 1.0]], "log"),     # nested
])
def test_axis_scale_is_linear_unless_the_range_spans_the_ratio(values, scale):
    assert F.axis_scale(values) == scale


def test_axis_scale_ratio_is_the_threshold_and_is_checked():
    assert F.axis_scale([1.0, 20.0]) == "log" and F.axis_scale([1.0, 19.99]) == "linear"
    assert F.axis_scale([1.0, 3.0], ratio=2.0) == "log"
    for bad in (1.0, 0.5, "10"):
        with pytest.raises(ParameterError, match=r"`ratio` must be a number > 1; got"):
            F.axis_scale([1.0, 2.0], ratio=bad)


def test_set_scales_sets_each_given_axis():
    P = F.plt()
    fig, ax = P.subplots()
    ax.set_yscale("log")
    assert F.set_scales(ax, x=[1e-3, 1.0]) == ("log", "log")   # y untouched
    assert F.set_scales(ax, x=[1.0, 1.1], y=[2.0, 2.2]) == ("linear", "linear")
    P.close(fig)


def test_bound_lines_keep_a_small_signal_on_its_own_scale():
    """A signal at 5 % of its bound: no lines, the axis on the signal's range, the bound
    stated and a % scale beside; at 80 %: dashed lines at +-bound."""
    P = F.plt()
    fig, (a, b) = P.subplots(2, 1)
    t = np.linspace(0.0, 1.0, 200)
    a.plot(t, 0.05 * np.sin(6 * t))
    assert not F.bound_lines(a, 1.0, "hard bound", "N m")
    lo, hi = a.get_ylim()
    assert -0.1 < lo < -0.04 and 0.04 < hi < 0.1
    assert len(a.child_axes) == 1 and "peak is 5 %" in a.texts[0].get_text()
    b.plot(t, 0.8 * np.sin(6 * t))
    assert F.bound_lines(b, 1.0, "hard bound")
    ys = sorted(ln.get_ydata()[0] for ln in b.get_lines()[1:])
    assert ys == [-1.0, 1.0] and b.get_ylim()[1] >= 1.0 and not b.child_axes
    P.close(fig)


def test_seeds_label():
    assert PF.seeds_label(range(1, 13)) == "seeds 1-12"
    assert PF.seeds_label([3, 1, 2, 2]) == "seeds 1-3"
    assert PF.seeds_label([1, 3, 7]) == "seeds 1, 3, 7"
    assert PF.seeds_label([1, 2]) == "seeds 1, 2" and PF.seeds_label([4]) == "seed 4"
    assert PF.seeds_label([]) == "no seeds"


def _rows(scen: str, seeds) -> list[dict]:
    """A synthetic per-run table: MPC, tube and hybrid tunings whose RMS torque spans 1 %
    and whose RMS torque rate spans a factor 100; attitude errors of a factor 3."""
    rng = np.random.default_rng(7)
    rows = []
    tunings = {"mpc": [(0.05, 9e-3), (0.5, 5e-3), (5.0, 3e-3)],
               "tube": [(2.0, 4e-3), (4.0, 3.5e-3)], "hybrid": [(0.4, 4.5e-3), (1.0, 3.2e-3)]}
    for arch, pts in tunings.items():
        for i, (dtau, att) in enumerate(pts):
            for s in seeds:
                e = 1.0 + 0.01 * rng.standard_normal()
                rows.append({"run": f"frontier_x_{arch}", "scenario": scen, "arch": arch,
                             "tuning": f"k={i}", "seed": s, "status": "ok",
                             "dtau": dtau * e, "att": att * e,
                             "tau": 0.0840 * (1 + 0.01 * i / len(pts)) * e,
                             "pos": 0.08 * e})
    return rows


def test_frontier_figure_chooses_each_axis_by_its_range(tmp_path, monkeypatch):
    """RMS torque over a 1 % range: linear; RMS torque rate over a factor 100: log; the
    title names the seeds of the table; every panel has data and the figure is closed."""
    P = F.plt()
    got = {}

    def keep(fig, path):  # (saving draws it: every artist renders)
        got["fig"], got["path"] = fig, path
        return F._save(fig, path)

    monkeypatch.setattr(PF, "_save", keep)
    scen = plan.REGIMES["a"][0]
    path = PF.frontier_figure(P, tmp_path, _rows(scen, (2, 3, 4, 5)), "a")
    assert path == tmp_path / "frontier_a.png" and path.stat().st_size > 20_000
    axes = {ax.get_xlabel(): ax for ax in got["fig"].axes if ax.get_xlabel()}
    by_label = [(ax.get_xlabel(), ax.get_xscale(), ax.get_yscale()) for ax in got["fig"].axes
                if ax.get_xlabel()]
    assert ("RMS torque [N m]", "linear", "linear") in by_label
    assert ("RMS torque rate [N m/s]", "log", "linear") in by_label
    # the compared points (hybrid 0.4, 1; MPC 0.5, 5; tube 2, 4) span 12.5 < 20: linear
    assert axes["RMS torque rate of the compared point [N m/s]"].get_xscale() == "linear"
    assert "seeds 2-5 (4 paired seeds per tuning)" in got["fig"]._suptitle.get_text()
    assert all(ax.has_data() for ax in got["fig"].axes if ax.get_xlabel())
    assert got["fig"].number not in P.get_fignums()


def test_a_log_axis_over_few_decades_is_ticked_at_1_2_5_with_plain_labels():
    """0.015 .. 0.7 (1.7 decades): majors at 0.02, 0.05, 0.1, 0.2, 0.5 labelled as such,
    minor ticks unlabelled; over 6 decades matplotlib's own ticks stay."""
    P = F.plt()
    fig, (a, b) = P.subplots(1, 2)
    a.plot([0.0, 1.0], [0.015, 0.7])
    assert F.set_scales(a, y=[0.015, 0.7]) == ("linear", "log")
    a.set_ylim(0.015, 0.7)
    fig.canvas.draw()
    ticks = [t for t in a.get_yticks() if 0.015 <= t <= 0.7]
    assert ticks == pytest.approx([0.02, 0.05, 0.1, 0.2, 0.5])
    labels = [t.get_text() for t in a.get_yticklabels() if t.get_text()]
    assert {"0.02", "0.05", "0.1", "0.2", "0.5"} <= set(labels)
    assert all(not t.get_text() for t in a.yaxis.get_minorticklabels())
    b.plot([0.0, 1.0], [1e-7, 0.1])
    F.set_scales(b, y=[1e-7, 0.1])
    assert type(b.yaxis.get_major_locator()).__name__ == "LogLocator"
    assert type(b.yaxis.get_major_formatter()).__name__ != "FuncFormatter"
    P.close(fig)
