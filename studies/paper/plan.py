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
* attitude PID (D on the measured rate, with integral): ``omega`` 10, 25, 35 rad/s
  (damping 0.8), and the tube-matched gains (``tuning = "tube"``).
* PID cascade (own position PID, no graph): attitude ``omega`` 10, 15, 25 rad/s.
* LQR clipped onto both bounds: ``q_angle`` 250, 2000, 8000, 32000.
* switching laws: the constraint guard at 10, 30, 60 % of a bound; the disturbance
  guard at 0.1, 0.2, 0.3 of W; the random time share at 10-90 % TUBE in slots of 0.5 s
  (the hybrid's dwell).
"""

from __future__ import annotations

from pathlib import Path

from hycosim.automaton.exceptions import ParameterError
from hycosim.studies.controllers import Knob

# (ARCHS, FIXED and SWITCHED are read from the registry when asked: see __getattr__.)
__all__ = ["CHECKED", "DETAIL", "GRIDS", "HAND", "LAWS", "LAW_LEVELS", "NMPC", "QUICK_SEEDS",
           "REGIMES", "SEEDS", "STORED", "TRAIN_SEEDS", "VALIDATION_SEEDS", "Arch", "archs",
           "cases", "grid", "knobs", "load_tunings", "nmpc_points", "nmpc_seeds", "nmpc_tuning",
           "regime_of", "searched", "stored", "stored_search"]

#: Seeds of every noisy measurement (paired: seed s gives agent i the noise stream
#: 1000 s + i whatever the controller); ``--quick`` uses the first three. Twelve keep the
#: full study inside its 5 minutes on 2 cores; paired differences need far fewer seeds
#: than unpaired ones for the same interval (the noise realisation cancels).
SEEDS = tuple(range(1, 13))
QUICK_SEEDS = SEEDS[:3]

#: The regimes: key -> (scenario, title).
REGIMES = {
    "a": ("paper-noise", "(a) paper-noise: the paper's noise, no bound active"),
    "b": ("paper-bounds", "(b) paper-bounds: bounds as tight as the tube allows, "
                          "disturbance inside W"),
    "c": ("paper-bursts", "(c) paper-bursts: noise bursts (1 s in 5 s, 3x sigma on roll, "
                          "pitch) and calm"),
    "d": ("paper-maneuver", "(d) paper-maneuver: an aggressive manoeuvre where the torque "
                            "bounds bind"),
    "e": ("regime-bounds", "(e) regime-bounds: the manoeuvre with a yaw gust, the MPC's "
                           "command on a bound in about 40 % of agent-steps"),
    "f": ("regime-worst-case", "(f) regime-worst-case: W's vertex disturbance against an "
                               "attitude-error bound the tube must keep"),
    "g": ("regime-mismatch", "(g) regime-mismatch: one sample of torque delay the "
                             "controllers do not model"),
}


class Arch:
    """An architecture as the study runs it: its key, label, controller kind, the tuning
    grid (scenario overrides per point, the paper's or the scenario's own tuning
    first-class among them), the points ``--quick`` keeps, the index of the scenario's
    own tuning (``default``) and its colour and marker on the figures."""

    def __init__(self, key: str, label: str, kind: str, points: list[dict], quick: list[int],
                 default: int, switched: bool = False, style: tuple[str, str] = ("k", "o")):
        self.key, self.label, self.kind = key, label, kind
        self.points, self.quick, self.default = points, quick, default
        self.switched, self.style = switched, style

    @property
    def default_point(self) -> dict:
        """The overrides of the scenario's own tuning (``points[default]``)."""
        return self.points[self.default]

    @property
    def default_tuning(self) -> str:
        """The scenario's own tuning as the table labels it (:func:`tuning_label`)."""
        return tuning_label(self.default_point)


def _pts(key: str, values, extra: dict | None = None) -> list[dict]:
    return [{key: v, **(extra or {})} for v in values]


#: Each registered architecture's grid: kind -> (points, the points ``--quick`` keeps,
#: the index of the scenario's own tuning). A kind without one (a new architecture) runs
#: at the scenario's tuning alone.
GRIDS: dict[str, tuple[list[dict], list[int], int]] = {
    "mpc": ([{"controller.mpc.q_angle": q, "controller.mpc.q_rate": q / 100}
             for q in (250.0, 500.0, 1000.0, 2000.0, 4000.0, 8000.0)], [2, 3, 5], 2),
    "tube": (_pts("controller.tube.lqr_q_angle", (500.0, 1000.0, 2000.0, 8000.0)), [0, 2], 2),
    "hybrid": (_pts("controller.hybrid.eps", (3e-4, 7e-4, 1e-3, 2e-3))
               + [{"controller.hybrid.eps": 7e-4, "controller.hybrid.hysteresis": 0.0,
                   "controller.hybrid.dwell": 0.0},
                  {"controller.hybrid.eps": 7e-4, "controller.hybrid.dwell_edges": "to-mpc"}],
               [1, 3], 1),
    "pd": (_pts("controller.pd.omega", (10.0, 20.0, 30.0, 45.0)), [0, 2], 2),
    "pid-attitude": (_pts("controller.pid-attitude.omega", (10.0, 25.0, 35.0))
                     + [{"controller.pid-attitude.tuning": "tube"}], [1, 3], 3),
    "pid": (_pts("controller.pid.omega", (10.0, 15.0, 25.0)), [1, 2], 1),
    "lqr": (_pts("controller.lqr.q_angle", (250.0, 2000.0, 8000.0, 32000.0)), [0, 2], 1),
}

_LAW = "controller.hybrid.switching"
_LEVEL = "controller.hybrid.switch_level"
#: The alternative switching laws: the hybrid with another law in place of the error guard.
LAWS = [
    Arch("sw_constraint", "switch on constraint activity", "hybrid",
         _pts(_LEVEL, (0.1, 0.3, 0.6), {_LAW: "constraint"}), [0, 2], 1, True, ("C8", "<")),
    Arch("sw_disturbance", "switch on the disturbance estimate", "hybrid",
         _pts(_LEVEL, (0.1, 0.2, 0.3), {_LAW: "disturbance"}), [0, 2], 1, True, ("C9", ">")),
    Arch("sw_random", "random time share (null)", "hybrid",
         _pts(_LEVEL, (0.1, 0.3, 0.5, 0.7, 0.9), {_LAW: "random"}), [0, 2, 4], 2, True,
         ("k", "*")),
]


def archs() -> list[Arch]:
    """Every registered architecture (:mod:`studies.controllers`, in its order) with its
    grid, then the switching laws. The NMPC's label says where it runs (:data:`NMPC`)."""
    from hycosim.studies.controllers import registered

    def label(a) -> str:
        if a.kind != "nmpc":
            return a.label
        regs = ", ".join(f"({r})" for r in NMPC["regimes"])
        s = NMPC["seeds"]
        return (f"{a.label} at the MPC's frontier tunings, {regs}, "
                + (f"seed {s[0]}" if len(s) == 1 else f"seeds {s[0]}-{s[-1]}"))

    return [Arch(a.kind, label(a), a.kind, *GRIDS.get(a.kind, ([{}], [0], 0)),
                 switched=a.switched, style=a.style) for a in registered()] + LAWS


def __getattr__(name: str):
    """``ARCHS``, ``FIXED`` (the architectures that do not switch, which the verdicts
    judge) and ``SWITCHED``, read from the registry when asked (so a registered
    architecture is in the plan). The NMPC is in ``ARCHS`` alone: it runs at the MPC's
    tunings on fewer seeds (:data:`NMPC`), drawn beside the MPC and costed, not judged."""
    if name == "ARCHS":
        return archs()
    if name in ("FIXED", "SWITCHED"):  # (the NMPC is neither: it is not judged, NMPC)
        return [a.key for a in archs() if a.switched == (name == "SWITCHED")
                and a.key != "nmpc"]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def grid(quick: bool) -> list[tuple[Arch, int, dict]]:
    """``(arch, point index, overrides)`` of every frontier point."""
    return [(a, i, p) for a in archs() for i, p in enumerate(a.points)
            if not quick or i in a.quick]


def tuning_label(overrides: dict) -> str:
    """A tuning as ``key=value`` text, each key by its last part unless two tables share
    it (the hybrid's ``mpc.q_angle`` and ``tube.q_angle``); the scenario's own tuning:
    ``scenario``."""
    keys = [k for k in overrides if k != _LAW]
    last = [k.split(".")[-1] for k in keys]

    def name(k: str) -> str:
        return k.split(".")[-1] if last.count(k.split(".")[-1]) == 1 else \
            ".".join(k.split(".")[1:])

    def value(v) -> str:
        return f"{v:.4g}" if isinstance(v, float) else str(v)

    return ", ".join(f"{name(k)}={value(overrides[k])}" for k in keys) or "scenario"


#: The runs behind the paper's figures and the cause-by-cause claims, in-process with
#: their traces and event logs: (key, scenario, arch, overrides). The regime runs among
#: them stand for their frontier point (not run twice).
def _own(kind: str) -> dict:
    """The scenario's own tuning of ``kind`` in its grid (the regime runs stand for it)."""
    points, _, default = GRIDS[kind]
    return points[default]


DETAIL: tuple[tuple[str, str, str, dict], ...] = (
    ("nominal", "paper-nominal", "hybrid", {}),
    ("noise", "paper-noise", "hybrid", _own("hybrid")),
    ("noise_mpc", "paper-noise", "mpc", _own("mpc")),
    ("noise_tube", "paper-noise", "tube", _own("tube")),
    ("noise_pid-attitude", "paper-noise", "pid-attitude", _own("pid-attitude")),
    ("noise_pid", "paper-noise", "pid", _own("pid")),
    ("bounds", "paper-bounds", "hybrid", _own("hybrid")),
    ("bounds_mpc", "paper-bounds", "mpc", _own("mpc")),
    ("bounds_tube", "paper-bounds", "tube", _own("tube")),
    ("maneuver", "paper-maneuver", "hybrid", {}),
    ("maneuver_mpc", "paper-maneuver", "mpc", {}),
    ("maneuver_tube", "paper-maneuver", "tube", {}),
    ("fault", "paper-fault", "hybrid", {}),
)


def arch(key: str) -> Arch:
    """The architecture (or switching law) of ``key``."""
    for a in archs():
        if a.key == key:
            return a
    raise KeyError(key)


# --------------------------------------------------------------- frontiers by search

#: Seeds the search runs on; the study reports on plan.SEEDS only (held out).
TRAIN_SEEDS = tuple(range(101, 105))
#: Seeds a search's frontier candidates are re-run on before they are stored (a tuning
#: that loses control there is dropped), disjoint from both the training and the study's.
VALIDATION_SEEDS = tuple(range(105, 113))
#: The stored tunings the study evaluates.
STORED = Path(__file__).with_name("tunings.toml")
#: The switching laws searched beside the hybrid: its space with the law's level in place
#: of the error guard's eps (the random law is the null: matched, not searched).
LAW_LEVELS = {"sw_constraint": Knob("controller.hybrid.switch_level", 0.05, 0.95),
              "sw_disturbance": Knob("controller.hybrid.switch_level", 0.02, 1.0, log=True)}


def knobs(arch: str) -> tuple[Knob, ...]:
    """``arch``'s search space: the registry's (:func:`studies.controllers.space`: every
    weight apart, horizons, gains; the hybrid's two controllers and its guard jointly) or
    a switching law's (:data:`LAW_LEVELS`)."""
    from hycosim.studies.controllers import space

    if arch in LAW_LEVELS:
        return tuple(k for k in space("hybrid") if k.key != "controller.hybrid.eps") \
            + (LAW_LEVELS[arch],)
    return space(arch)


def searched() -> list[str]:
    """The architectures the study searches: every registered one but the NMPC (run at
    the MPC's frontier tunings, :data:`NMPC`), and the laws."""
    from hycosim.studies.controllers import kinds

    return [*(k for k in kinds() if k != "nmpc"), *LAW_LEVELS]


#: Where the study runs the Gauss-Newton NMPC (``controller.kind = "nmpc"``): at the MPC's
#: stored frontier tunings (its table takes the MPC's horizons and weights, its iteration
#: cap its own default), in the regimes and on the held-out seeds that its cost allows
#: (``studies/benchmarks/nmpc_cost.py --frontier`` measures what a regime's NMPC frontier
#: costs per seed; the study must stay within 5 minutes on 2 cores). Not searched: the
#: question is what the nonlinear model buys at the MPC's own tunings. ``points``: how many
#: of the frontier's points, spread along it (:func:`studies.paper.search.thin`);
#: ``max_iter``: its iteration cap (``controller.nmpc.max_iter``; in regime (a) the
#: Gauss-Newton iteration converges in one step, 0.99 accepted steps per solve at the cap
#: of 20, so a cap of 1 skips only the second step's convergence test: the benchmark
#: compares both caps' metrics). ``--quick`` runs its first seed at the point of the
#: shortest horizon (the frontier's end of 60 steps alone took 21 s of CPU there).
NMPC: dict = {"regimes": ("a",), "seeds": SEEDS[:1], "points": 5, "max_iter": 1}


def nmpc_tuning(mpc_overrides: dict) -> dict:
    """An MPC tuning's overrides as the NMPC's (``controller.mpc.X`` ->
    ``controller.nmpc.X``; the NMPC's table has the MPC's horizons and weights)."""
    from hycosim.studies.controllers.nmpc import NMPCSettings

    fields = {f for f in NMPCSettings.__dataclass_fields__}
    out = {}
    for k, v in mpc_overrides.items():
        name = k.removeprefix("controller.mpc.")
        if name == k or name not in fields:
            raise ParameterError(f"`mpc_overrides` must hold `controller.mpc.<key>` keys of "
                                 f"the NMPC's table {sorted(fields)}; got {k!r}.")
        out[f"controller.nmpc.{name}"] = v
    return out


def nmpc_points(regime: str, max_iter: int | None = None) -> list[dict]:
    """The NMPC's overrides at each of ``regime``'s stored MPC frontier points (as the
    MPC's frontier cases load them: its scenario tuning beneath) with the iteration cap
    ``max_iter`` (default :data:`NMPC`'s), none without a store."""
    mpc = stored_search(regime, "mpc")
    base = arch("mpc").default_point
    cap = NMPC["max_iter"] if max_iter is None else max_iter
    return [{**nmpc_tuning({**base, **p["tuning"]}), "controller.nmpc.max_iter": cap}
            for p in (mpc or {}).get("points", ())]


def nmpc_seeds(quick: bool) -> tuple[int, ...]:
    """The held-out seeds the NMPC's frontier runs on (:data:`NMPC`)."""
    return NMPC["seeds"][:1] if quick else NMPC["seeds"]


def load_tunings(path: Path = STORED) -> dict:
    """The stored tunings (:func:`tune`'s output)."""
    import tomllib

    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ParameterError(f"no stored tunings at {path}: run `hycosim study tune`") from None



#: Tunings a hand tuner tries first, in every direction the search could have missed
#: (each weight apart, the horizons; for the hybrid, those MPCs under the guard): the
#: study runs them on its seeds and says whether any beats the searched frontier.
HAND: dict[str, list[dict]] = {
    "mpc": [{"controller.mpc.q_angle": q, "controller.mpc.q_rate": r}
            for q in (250.0, 1000.0, 4000.0, 16000.0, 64000.0)
            for r in (1.0, 10.0, 100.0, 1000.0)]
    # light weights, where hand tunings beat stored frontiers by 2-2.5 % (regimes b, g)
    + [{"controller.mpc.q_angle": q, "controller.mpc.q_rate": r}
       for q in (30.0, 100.0) for r in (0.03, 0.1, 0.3)]
    + [{"controller.mpc.q_angle": 4000.0, "controller.mpc.q_rate": 100.0,
        "controller.mpc.Np": n, "controller.mpc.Nc": c} for n, c in ((40, 10), (12, 4))],
    "hybrid": [{"controller.mpc.q_angle": q, "controller.mpc.q_rate": r,
                "controller.hybrid.eps": e}
               for q, r in ((4000.0, 100.0), (16000.0, 100.0), (100.0, 0.1))
               for e in (3e-4, 1e-3, 3e-3)]
    + [{"controller.mpc.q_angle": 100.0, "controller.mpc.q_rate": 0.1,
        "controller.hybrid.eps": 1e-2}]
    + [{"controller.mpc.q_angle": 4000.0, "controller.mpc.q_rate": 100.0,
        "controller.hybrid.eps": 1e-3, "controller.hybrid.hysteresis": 0.0,
        "controller.hybrid.dwell": 0.0},
       {"controller.tube.lqr_q_angle": 8000.0, "controller.hybrid.eps": 1e-3}],
}
#: Frontier points ``--quick`` keeps of each stored frontier (spread along it).
QUICK_POINTS = 3
#: The cheap convergence check's move around each frontier point (one joint move each).
CHECK_FACTOR = 1.3
#: The architectures whose frontiers the study checks on its own seeds (one joint move
#: around each point, and the :data:`HAND` tunings): the MPC's and the hybrid's, which
#: the answer rests on. The others' convergence is their search's certificate (training
#: seeds); their checks cost a third of the study's runs.
CHECKED = ("mpc", "hybrid")


def regime_of(scenario: str) -> str | None:
    """The regime whose scenario ``scenario`` is, if any."""
    return next((r for r, (s, _) in REGIMES.items() if s == scenario), None)


def stored(path=None) -> dict:
    """The stored search results (``studies/paper/tunings.toml``, :mod:`.tune`), or an
    empty record where there are none."""
    p = STORED if path is None else path
    key = str(p)
    if key not in _STORED:
        try:
            _STORED[key] = load_tunings(p)
        except Exception:  # noqa: BLE001 - no file yet: every frontier is its hand grid
            _STORED[key] = {"meta": {}, "regimes": {}}
    return _STORED[key]


_STORED: dict[str, dict] = {}


def stored_search(regime: str, key: str) -> dict | None:
    """The stored search of ``key`` in ``regime`` (its record in tunings.toml), if any."""
    return stored().get("regimes", {}).get(regime, {}).get(key)


def cases(regime: str, key: str, quick: bool) -> list[tuple[str, dict]]:
    """``(role, overrides)`` of every frontier run of architecture ``key`` in ``regime``.

    Roles: ``mpc-frontier`` - the NMPC at the MPC's stored frontier points (where
    :data:`NMPC` runs it; none elsewhere); ``frontier`` - the stored search's frontier
    points (``--quick``: :data:`QUICK_POINTS` of them spread along it); ``check`` - one
    joint move of every knob around each frontier point
    (:func:`studies.paper.search.joint_moves`, full study only, the architectures of
    :data:`CHECKED`), the cheap convergence check on the study's seeds; ``hand`` -
    :data:`HAND`'s tunings (full study only); ``scenario`` - the scenario's own tuning (the
    hybrid's, and where nothing is stored). Without a stored search the architecture's
    hand grid (``grid``) is its frontier, as the report says.
    """
    from .search import Tried, joint_moves, thin

    a = arch(key)
    if key == "nmpc":  # at the MPC's frontier tunings, where affordable (NMPC)
        if regime not in NMPC["regimes"]:
            return []
        pts = nmpc_points(regime)
        if quick:  # its cheapest point (the shortest horizon: a cost per agent-step
            # about in proportion to it)
            pts = sorted(pts, key=lambda o: o["controller.nmpc.Np"])[:1]
        keep = thin([Tried(o, None) for o in pts], NMPC["points"])
        return _unique([("mpc-frontier", p.overrides) for p in keep])
    rec = stored_search(regime, key)
    # the scenario's own tuning: the hybrid's (the random null is matched to it) and an
    # unsearched architecture's (part of its grid); a searched frontier needs none
    own = rec is None or key == "hybrid"
    out: list[tuple[str, dict]] = [("scenario", a.default_point)] if own else []
    if rec is None:
        pts = [p for i, p in enumerate(a.points) if not quick or i in a.quick]
        return _unique(out + [("grid", p) for p in pts])
    front = [Tried({**a.default_point, **p["tuning"]}, None) for p in rec["points"]]
    keep = thin(front, QUICK_POINTS) if quick else front
    out += [("frontier", p.overrides) for p in keep]
    if not quick and key in CHECKED:
        out += [("check", o) for o in joint_moves(front, knobs(key), CHECK_FACTOR,
                                                    seed=len(regime))]
        out += [("hand", {**a.default_point, **o}) for o in HAND.get(key, [])]
    return _unique(out)


def _unique(cases: list[tuple[str, dict]]) -> list[tuple[str, dict]]:
    """``cases`` without a tuning met before (a hand tuning that is the scenario's own, a
    frontier point that is): the first role it came with is kept."""
    import json

    seen: set[str] = set()
    out = []
    for role, o in cases:
        k = json.dumps(o, sort_keys=True)
        if k not in seen:
            seen.add(k)
            out.append((role, o))
    return out
