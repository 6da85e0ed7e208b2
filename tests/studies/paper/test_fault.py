"""The fault study: bisection of the limit, the closed-form limits of paper-fault, the
offset-free tube and hybrid under loss of efficiency, the report text and the command."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hycosim.automaton.exceptions import ParameterError
from hycosim.components.quadrotor.plant import QuadrotorParams
from hycosim.components.quadrotor.trim import fault_limits
from hycosim.studies.builder import controllers
from hycosim.studies.paper import fault
from hycosim.studies.paper.fault import fault_scenario, survival
from hycosim.studies.paper.report import fault_findings, fault_rows
from hycosim.studies.scenario import load_scenario
from hycosim.studies.simulation import simulate_scenario

P = QuadrotorParams()


def test_the_three_limits_of_paper_fault_in_closed_form():
    """Box (D16): C q (1/eta - 1) = tau3 -> 0.7143; tightened: the same inside the tube's
    nominal yaw bound tau3 - h_KZ (0.0172 N m) -> 0.8204, the old offset-free tube's loss."""
    sc = load_scenario("paper-fault", {"controller.offset_free": True})
    _, tube, tau, _ = controllers(sc, P)
    q = P.m * P.g / 4
    (lim, *_) = fault_limits(P, tau, tube.kz)
    assert lim["box"] == pytest.approx(1 / (1 + tau[2] / (P.C * q)), rel=1e-12)
    assert lim["tightened"] == pytest.approx(1 / (1 + (tau[2] - tube.kz[2]) / (P.C * q)),
                                             rel=1e-12)
    assert (lim["physical"], lim["box"], lim["tightened"]) == pytest.approx(
        (0.5737, 0.7143, 0.8204), abs=1e-4)


@pytest.mark.parametrize("controller", ["tube", "hybrid"])
def test_offset_free_tube_and_hybrid_keep_control_past_the_old_0_82_limit_under_noise(
        controller):
    """eta = 0.80 < 0.8204 (the closed-form loss of the old design) under the paper's noise,
    20 seeds, 10 s after the fault: every seed keeps control, as offset-free MPC does (the
    envelope experiment, studies/paper/fault.py, bisects the limit with 60 s)."""
    sc = fault_scenario(0.80, 0, {"controller.offset_free": True}, after=10.0)
    res = survival(sc, controller, range(1, 21))
    assert res["p_survive"] == 1.0, res["losses"][:3]


def test_the_estimated_efficiency_converges_and_lets_the_hybrid_fly_at_0_6():
    sc = load_scenario("paper-fault", {"controller.allocation": "estimated", "duration": 15.0})
    sc = replace(sc, fault=(replace(sc.fault[0], eta=0.6),))
    tr, s, _ = simulate_scenario(sc, "hybrid")
    assert s["status"] == "ok"
    eta = tr["agent1.eta_hat"]
    far = np.abs(eta[:, 0] - 0.6) >= 0.02
    settled = tr.t[np.flatnonzero(far)[-1] + 1] - 10.0  # from then on within 0.02
    assert 0.0 < settled < 3.0
    np.testing.assert_array_equal(eta[:, 1:], 1.0)  # the healthy rotors are left alone
    np.testing.assert_array_equal(tr["agent0.eta_hat"], 1.0)  # and the healthy agents


def _synthetic(monkeypatch, threshold: float, calls: list):
    """Survival is 1 at and above ``threshold``, 0 below (no simulation)."""
    monkeypatch.setattr(fault, "fault_scenario", lambda eta, *a, **k: eta)
    monkeypatch.setattr(fault, "survival", lambda eta, ctrl, seeds: (
        calls.append(eta), {"eta": eta, "p_survive": float(eta >= threshold), "losses": []})[1])


def test_bisection_brackets_the_threshold_to_the_tolerance(monkeypatch):
    calls: list = []
    _synthetic(monkeypatch, 0.7234, calls)
    r = fault.smallest_surviving_eta("mpc", {}, 0, [1, 2], (0.6, 0.9), tol=1e-3)
    assert r["eta_lost"] < 0.7234 <= r["eta_min"] and r["eta_min"] - r["eta_lost"] <= 1e-3
    assert len(calls) == 2 + math.ceil(math.log2(0.3 / 1e-3))
    assert all(p["p_survive"] == (1.0 if p["eta"] >= r["eta_min"] else 0.0)
               for p in r["points"])
    assert [p["eta"] for p in r["points"]] == sorted(calls)


@pytest.mark.parametrize("threshold, eta_min, note", [(0.95, None, "loses a seed at 0.9"),
                                                     (0.5, 0.6, "below the bracket")])
def test_bisection_says_when_the_limit_is_outside_the_bracket(monkeypatch, threshold,
                                                              eta_min, note):
    _synthetic(monkeypatch, threshold, [])
    r = fault.smallest_surviving_eta("mpc", {}, 0, [1], (0.6, 0.9))
    assert r["eta_min"] == eta_min and note in r["note"]


def test_unknown_budget_is_refused():
    with pytest.raises(ParameterError, match=r"`budget` must be one of full, study, quick; "
                                             r"got 'huge'"):
        fault.fault_experiment(budget="huge")


def test_noisy_fleet_survives_above_the_box_limit_and_loses_below():
    """Offset-free MPC under the paper's noise, 2 seeds as one fleet: at 0.75 (above the box
    limit 1/1.4) every vehicle is kept, at 0.70 (below it: no trim within the torque box)
    every seed loses one, after the fault starts."""
    over = {"controller.offset_free": True}
    ok = fault.survival(fault.fault_scenario(0.75, 0, over, after=8.0), "mpc", [1, 2])
    lost = fault.survival(fault.fault_scenario(0.70, 0, over, after=8.0), "mpc", [1, 2])
    assert ok["p_survive"] == 1.0 and ok["losses"] == []
    assert lost["p_survive"] == 0.0 and {x["seed"] for x in lost["losses"]} == {1, 2}
    assert all(x["t"] > 10.0 and x["agent"] == 1 for x in lost["losses"])
    sc = fault.fault_scenario(0.7, 1, over, after=8.0, sets={"controller.offset_free": False,
                                                             "formation.k1": 2.0})
    # the configuration's keys win over a study's --set; other keys apply
    assert sc.controller.offset_free is True and sc.formation.k1 == 2.0
    assert sc.fault[0].rotor == 1 and sc.duration == pytest.approx(18.0)


def _env(tube_eta: float, mpc_eta: float, tol: float) -> dict:
    from hycosim.components.quadrotor.plant import QuadrotorParams, hover_thrust

    p = QuadrotorParams()
    lim = {"rotor": 0, "physical": hover_thrust(p) / (4 * p.t_max), "box": 1 / 1.4,
           "tightened": 0.8204}

    def e(label, ctrl, over, eta):
        pts = [{"eta": eta - tol, "p_survive": 0.25}, {"eta": eta, "p_survive": 1.0}]
        return {"label": label, "controller": ctrl, "overrides": over, "rotor": 0,
                "eta_min": eta, "eta_lost": eta - tol, "points": pts, "wall_time_s": 1.0}

    return {"budget": "study", "seeds": 4, "after_fault_s": 20.0, "tol": tol, "sets": {},
            "noise_sigma": [1.0, 1.0, 0.1], "agent": 1, "t_fault_s": 10.0, "limits": [lim],
            "closed_form": {"yaw_bound_Nm": 0.031392, "yaw_margin_Nm": 0.014206,
                            "yaw_per_rotor_Nm": 0.07848, "tightened": 0.82036},
            "before_fix": fault.BEFORE_FIX,
            "envelopes": [e("MPC", "mpc", {"controller.offset_free": True}, mpc_eta),
                          e("tube", "tube", {"controller.offset_free": True}, tube_eta),
                          e("known", "hybrid", {"controller.allocation": "known"}, 0.5781)]}


def test_report_text_follows_the_run():
    same = " ".join(fault_findings(_env(0.7171, 0.7163, 2e-3)))
    apart = " ".join(fault_findings(_env(0.7371, 0.7163, 2e-3)))
    assert "down to eta 0.7171, offset-free MPC down to 0.7163: the same within" in same
    assert "down to eta 0.7371" in apart and "above MPC's by 0.0208" in apart
    assert "every one of 4 seeds" in same and "bisected to 0.002" in same
    assert "lost control at eta 0.815 and the hybrid at 0.8" in same and "0.82036" in same
    assert "known efficiency (hybrid): every seed keeps its vehicles down to eta 0.5781" in same
    assert "at 0.5761 25% of the seeds do" in same
    header, rows = fault_rows(_env(0.7171, 0.7163, 2e-3))
    assert len(rows) == 3 and rows[1][2] == "0.7171" and len(header) == len(rows[0])


def test_closed_form_of_the_old_tube_matches_the_numerical_trim_limit():
    """1/(1 + (tau_yaw - (K Z)_yaw)/(C m g/4)) against fault_limits' tightened limit (a
    search over the trim's torque per axis) and the box limit 1/(1 + tau_yaw/(C m g/4))."""
    from hycosim.components.quadrotor.plant import QuadrotorParams, hover_thrust
    from hycosim.components.quadrotor.trim import fault_limits
    from hycosim.studies.builder import controllers

    sc = fault.fault_scenario(0.8, 0, {"controller.offset_free": True})
    p = QuadrotorParams(**{k: getattr(sc.plant, k) for k in ("m", "Ixx", "Iyy", "Izz", "l", "C",
                                                       "t_max", "g")})
    _, tube, tau, _ = controllers(sc, p)
    lim = fault_limits(p, tau, tube.kz)[0]
    per = p.C * hover_thrust(p) / 4
    assert 1 / (1 + (tau[2] - tube.kz[2]) / per) == pytest.approx(lim["tightened"], abs=1e-6)
    assert 1 / (1 + tau[2] / per) == pytest.approx(lim["box"], abs=1e-6)


class _Bar:
    def __init__(self):
        self.n, self.notes = 0, []

    def update(self, n, note=None):
        self.n += n
        self.notes.append(note)


def test_study_progress_counts_expected_cost_and_ends_at_its_total():
    """The study's bar advances by expected CPU seconds, not runs: a cheap sweep row moves it
    less than a detail run; a bisection that stops at its bracket still completes its
    configuration's share; from many threads at once the total comes out exact."""
    import threading

    from hycosim.studies.paper.study import _Work

    bar = _Bar()
    w = _Work(bar, runs=101, cost=100.0)
    w.expect_fault({"tube": {"run": 5.0, "total": 40.0}})
    w.update(1, "detail", cost=10.0)
    assert bar.n == 100 and "1/101 runs: detail" in bar.notes[-1]
    threads = [threading.Thread(target=lambda: [w.update(1, "sweep", cost=0.1)
                                               for _ in range(100)]) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    # 400 rows of 0.1 s (the threads ran 4 x 100; the plan said 100 runs: counting only)
    assert bar.n == 500 and w.done_runs == 401
    w.fault_run("tube", 0, {"eta": 0.72})
    assert bar.n == 550
    w.fault_done({"label": "tube", "rotor": 0})  # stopped early: the rest of its 40 s
    assert bar.n == 900
    w.update(0, "report", cost=10.0)
    assert bar.n == _Work.SCALE
    w.update(0, "more than planned", cost=5.0)
    assert bar.n == _Work.SCALE


def test_hycosim_study_fault_writes_the_envelope_and_its_figure(tmp_path, capsys):
    """`hycosim study fault --quick`: every configuration, the figure, the budget recorded;
    the folder is the command's own (a second run needs --force)."""
    import json

    from hycosim.studies.cli import main

    out = tmp_path / "f"
    assert main(["study", "fault", "--quick", "--out", str(out)]) == 0
    res = json.loads((out / "fault_envelope_noise.json").read_text())
    assert res["budget"] == "quick" and res["seeds"] == fault.BUDGETS["quick"]["seeds"]
    assert [e["label"] for e in res["envelopes"]] == [c[0] for c in fault.CONFIGS]
    assert (out / "fig_fault_envelope_noise.png").stat().st_size > 10_000
    printed = capsys.readouterr().out
    assert all(f"{e['label']}, rotor 0: smallest surviving eta" in printed
               for e in res["envelopes"])
    assert main(["study", "fault", "--quick", "--out", str(out)]) == 2


@pytest.mark.parametrize("option, value, message", [
    ("--dask", "local", "hycosim study: error: `--dask` is not supported by `study fault` "
                        "(its runs use local worker processes, --workers); run the frontier "
                        "study (`study paper --dask`) with --dask or drop it; got 'local'."),
    ("--duration", "5", "hycosim study: error: `--duration` is not supported by `study fault` "
                        "(each run lasts its --fault budget's time after the fault: full 60 s, "
                        "study 20 s, quick 10 s); choose a budget with --fault or drop it; "
                        "got 5."),
])
def test_hycosim_study_fault_refuses_what_it_cannot_honour(tmp_path, capsys, monkeypatch,
                                                          option, value, message):
    """`--dask` and `--duration` are the paper study's: `study fault` refuses them (exit 2,
    the option named) before any run, and writes nothing."""
    import hycosim.studies.paper.study as study
    from hycosim.studies.cli import main

    def never(*a, **k):
        raise AssertionError("run_fault must not be called")
    monkeypatch.setattr(study, "run_fault", never)
    out = tmp_path / "f"
    assert main(["study", "fault", "--quick", option, value, "--out", str(out)]) == 2
    assert capsys.readouterr().err.splitlines() == [message]
    assert not out.exists()
