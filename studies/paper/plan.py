"""What the study runs: the regimes, each architecture's tuning grid, the switching laws,
the detail runs behind the paper's figures, and the seeds (full and ``--quick``).

Grids (why these points):

* MPC: ``q_angle`` from 250 to 8000 in factors of 2 (the paper's 1000 in the middle):
  the error weight against the fixed rate weight ``r_rate`` = 1 moves the closed
  loop from soft to stiff; ``q_rate`` follows as 1 % of it, as in the paper.
* tube-MPC: the ancillary LQR's ``lqr_q_angle`` 500, 1000, 2000 (the paper's), 8000;
  W stays the scenario's, since a smaller W no longer covers the
  noise (no guarantee) and a larger one empties the tightened yaw bounds.
* hybrid (the paper's error guard): ``eps`` 3e-4, 7e-4, 1e-3, 2e-3 rad around the
  scenario's 7e-4 with the study's hysteresis 1e-4 rad and dwell 0.5 s, plus exact
  switching (no hysteresis, no dwell) and the dwell on TUBE -> MPC only at 7e-4.
* PD on the error xi (clipped onto both bounds, like every MPC-family input):
  natural frequency 10, 20, 30, 45 rad/s at damping 1 (the tube's LQR closes at about
  30 rad/s).
* attitude PID (D on the measured rate, with integral): ``pid_omega`` 10, 25, 35 rad/s
  (damping 0.8), and the tube-matched gains (``pid_tuning = "tube"``).
* PID cascade (own position PID, no graph): attitude ``pid_omega`` 10, 15, 25 rad/s.
* LQR clipped onto both bounds: ``lqr_q_angle`` 250, 2000, 8000, 32000.
* switching laws: the constraint guard at 10, 30, 60 % of a bound; the disturbance
  guard at 0.1, 0.2, 0.3 of W; the random time share at 10-90 % TUBE in slots of 0.5 s
  (the hybrid's dwell).
"""

from __future__ import annotations

__all__ = ["ARCHS", "DETAIL", "FIXED", "QUICK_SEEDS", "REGIMES", "SEEDS", "SWITCHED",
           "Arch", "grid"]

#: Seeds of every noisy measurement (paired: seed s gives agent i the noise stream
#: 1000 s + i whatever the controller); ``--quick`` uses the first three. Twelve keep the
#: full study inside its 5 minutes on 2 cores; paired differences need far fewer seeds
#: than unpaired ones for the same interval (the noise realisation cancels).
SEEDS = tuple(range(1, 13))
QUICK_SEEDS = SEEDS[:3]

#: The three regimes: key -> (scenario, title).
REGIMES = {
    "a": ("paper-noise", "(a) paper-noise: the paper's noise, no bound active"),
    "b": ("paper-bounds", "(b) paper-bounds: bounds as tight as the tube allows, "
                          "disturbance inside W"),
    "c": ("paper-bursts", "(c) paper-bursts: noise bursts (1 s in 5 s, 3x sigma on roll, "
                          "pitch) and calm"),
}


class Arch:
    """An architecture: its label, controller kind, the tuning grid (scenario overrides
    per point, the paper's or the scenario's own tuning first-class among them) and the
    points ``--quick`` keeps."""

    def __init__(self, key: str, label: str, kind: str, points: list[dict], quick: list[int],
                 default: int, switched: bool = False):
        self.key, self.label, self.kind = key, label, kind
        self.points, self.quick, self.default = points, quick, default
        self.switched = switched


def _pts(key: str, values, extra: dict | None = None) -> list[dict]:
    return [{key: v, **(extra or {})} for v in values]


ARCHS = [
    Arch("mpc", "MPC only", "mpc",
         [{"controller.q_angle": q, "controller.q_rate": q / 100}
          for q in (250.0, 500.0, 1000.0, 2000.0, 4000.0, 8000.0)], [2, 3, 5], 2),
    Arch("tube", "tube-MPC only", "tube",
         _pts("controller.lqr_q_angle", (500.0, 1000.0, 2000.0, 8000.0)), [0, 2], 2),
    Arch("hybrid", "hybrid (error guard)", "hybrid",
         _pts("controller.eps", (3e-4, 7e-4, 1e-3, 2e-3))
         + [{"controller.eps": 7e-4, "controller.hysteresis": 0.0, "controller.dwell": 0.0},
            {"controller.eps": 7e-4, "controller.dwell_edges": "to-mpc"}], [1, 3], 1, True),
    Arch("pd", "PD on the error", "pd", _pts("controller.pd_omega", (10.0, 20.0, 30.0, 45.0)),
         [0, 2], 2),
    Arch("pid_att", "attitude PID (rate D)", "pid-attitude",
         _pts("controller.pid_omega", (10.0, 25.0, 35.0)) + [{"controller.pid_tuning": "tube"}],
         [1, 3], 3),
    Arch("pid", "PID cascade", "pid", _pts("controller.pid_omega", (10.0, 15.0, 25.0)),
         [1, 2], 1),
    Arch("lqr", "LQR, clipped", "lqr",
         _pts("controller.lqr_q_angle", (250.0, 2000.0, 8000.0, 32000.0)), [0, 2], 1),
    Arch("sw_constraint", "switch on constraint activity", "hybrid",
         _pts("controller.switch_level", (0.1, 0.3, 0.6), {"controller.switching": "constraint"}),
         [0, 2], 1, True),
    Arch("sw_disturbance", "switch on the disturbance estimate", "hybrid",
         _pts("controller.switch_level", (0.1, 0.2, 0.3), {"controller.switching": "disturbance"}),
         [0, 2], 1, True),
    Arch("sw_random", "random time share (null)", "hybrid",
         _pts("controller.switch_level", (0.1, 0.3, 0.5, 0.7, 0.9),
              {"controller.switching": "random"}), [0, 2, 4], 2, True),
]
FIXED = [a.key for a in ARCHS if not a.switched]
SWITCHED = [a.key for a in ARCHS if a.switched]
_BY_KEY = {a.key: a for a in ARCHS}


def grid(quick: bool) -> list[tuple[Arch, int, dict]]:
    """``(arch, point index, overrides)`` of every frontier point."""
    return [(a, i, p) for a in ARCHS for i, p in enumerate(a.points)
            if not quick or i in a.quick]


def tuning_label(overrides: dict) -> str:
    """A tuning as ``key=value`` text (the scenario's own tuning: ``scenario``)."""
    return ", ".join(f"{k.split('.')[-1]}={v:g}" if isinstance(v, float) else
                     f"{k.split('.')[-1]}={v}" for k, v in overrides.items()
                     if k != "controller.switching") or "scenario"


#: The runs behind the paper's figures and the cause-by-cause claims, in-process with
#: their traces and event logs: (key, scenario, arch, overrides). The regime runs among
#: them stand for their frontier point (not run twice).
DETAIL = (
    ("nominal", "paper-nominal", "hybrid", {}),
    ("noise", "paper-noise", "hybrid", {"controller.eps": 7e-4}),
    ("noise_mpc", "paper-noise", "mpc", {"controller.q_angle": 1000.0, "controller.q_rate": 10.0}),
    ("noise_tube", "paper-noise", "tube", {"controller.lqr_q_angle": 2000.0}),
    ("noise_pid_att", "paper-noise", "pid_att", {"controller.pid_tuning": "tube"}),
    ("noise_pid", "paper-noise", "pid", {"controller.pid_omega": 15.0}),
    ("bounds", "paper-bounds", "hybrid", {"controller.eps": 7e-4}),
    ("bounds_mpc", "paper-bounds", "mpc", {"controller.q_angle": 1000.0,
                                           "controller.q_rate": 10.0}),
    ("bounds_tube", "paper-bounds", "tube", {"controller.lqr_q_angle": 2000.0}),
    ("maneuver", "paper-maneuver", "hybrid", {}),
    ("maneuver_mpc", "paper-maneuver", "mpc", {}),
    ("maneuver_tube", "paper-maneuver", "tube", {}),
    ("fault", "paper-fault", "hybrid", {}),
)


def arch(key: str) -> Arch:
    return _BY_KEY[key]
