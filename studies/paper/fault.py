"""The fault envelope as an experiment (issue 24): each controller's smallest surviving
rotor efficiency, bisected under the paper's noise over many seeds, against the three
analytic limits (physical, box, tightened) of
:func:`components.quadrotor.trim.fault_limits`.

For one configuration (controller, offset-free or not, allocation) and one faulty
rotor, a run is ``paper-fault`` with the paper's attitude noise (``paper-noise``'s
``noise_sigma``, from t = 0) and the fault's ``eta``; all seeds run as one fleet
(:func:`studies.simulation.simulate_seeds`). A seed survives when no vehicle of its formation
loses control (a formation loss does not count: the vehicles fly). The smallest
surviving eta is bisected with the invariant "every seed survives at ``hi``, not every
seed at ``lo``", to ``tol``. Every evaluated eta is a point of the survival
probability curve drawn by :func:`plot_fault_envelope`.

:func:`fault_experiment` is what the study calls, within one of :data:`BUDGETS`: the
study's own (fewer seeds, a shorter window after the fault, a coarser tolerance, one
rotor) keeps ``hycosim study paper`` within its time; ``full`` is ``hycosim study fault``.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from hycosim.studies.scenario import Scenario

__all__ = ["BEFORE_FIX", "BUDGETS", "CONFIGS", "expected_cost", "fault_experiment",
           "fault_scenario",
           "plot_fault_envelope", "smallest_surviving_eta", "survival"]

#: The configurations of the envelope: (label, controller, scenario overrides, bracket).
#: A bracket's bottom may name a limit of :func:`~components.quadrotor.trim.fault_limits`:
#: :data:`BELOW` under it. Below the box limit no trim exists within the controllers'
#: torque box with the plain mixer (below the physical one, within the rotors at all), so
#: those runs must lose a vehicle; a bracket far below costs most (a lost vehicle tumbles
#: for the rest of the run, every step a fallback), hence brackets just below the limit.
CONFIGS = (
    ("MPC, offset-free", "mpc", {"controller.offset_free": True}, ("box", 0.80)),
    ("tube, offset-free", "tube", {"controller.offset_free": True}, ("box", 0.80)),
    ("hybrid, offset-free", "hybrid", {"controller.offset_free": True}, ("box", 0.80)),
    ("hybrid, allocation (known eta)", "hybrid", {"controller.allocation": "known"},
     ("physical", 0.80)),
    ("hybrid, allocation (estimated eta)", "hybrid", {"controller.allocation": "estimated"},
     ("physical", 0.80)),
)

#: How far below a named limit a bracket starts.
BELOW = 0.01

#: Expected CPU cost of one agent-step of a configuration's bisection runs, microseconds of
#: one core, measured with the study's budget on 2 cores (the lost runs near the limit
#: dominate: a tumbling vehicle's QP falls back every step); for the study's ETA only.
COST_US = {"MPC, offset-free": 5.0, "tube, offset-free": 45.0, "hybrid, offset-free": 45.0,
           "hybrid, allocation (known eta)": 10.0, "hybrid, allocation (estimated eta)": 7.0}

#: The experiment's budgets: seeds, seconds of flight after the fault, bisection
#: tolerance, rotors, configurations (None: all of :data:`CONFIGS`).
BUDGETS = {
    "full": {"seeds": 20, "after": 60.0, "tol": 1e-3, "rotors": (0, 1), "configs": None},
    "study": {"seeds": 4, "after": 20.0, "tol": 2e-3, "rotors": (0,), "configs": None},
    "quick": {"seeds": 3, "after": 10.0, "tol": 0.02, "rotors": (0,), "configs": None},
}

#: What the first offset-free tube did before the fix of D22 (docs/decisions.md): the
#: efficiencies at which it and the hybrid lost control in paper-fault (no noise). That
#: tube no longer exists, so these are the record, not a run of this study.
BEFORE_FIX = {"tube": 0.815, "hybrid": 0.80}


def expected_cost(budget: str = "study", configs=CONFIGS) -> dict[str, dict]:
    """Expected CPU seconds of one run (``run``) and of the whole envelope (``total``,
    summed over the budget's rotors) of each configuration under ``budget``: its
    bisection's runs times :data:`COST_US`."""
    from hycosim.components.quadrotor.plant import QuadrotorParams, hover_thrust, torque_bounds
    from hycosim.components.quadrotor.trim import fault_trim_limit

    bud, p = BUDGETS[budget], QuadrotorParams()
    lim = {"box": min(r["eta_min"] for r in fault_trim_limit(p, torque_bounds(p))),
           "physical": hover_thrust(p) / (4.0 * p.t_max)}
    sc = fault_scenario(0.8, 0, after=bud["after"], noise=False)
    steps = round(sc.duration / sc.dt) * sc.formation.agents * bud["seeds"]
    out = {}
    for label, _, _, (lo, hi) in configs:
        lo = lim[lo] - BELOW if isinstance(lo, str) else lo
        runs = 2 + math.ceil(math.log2((hi - lo) / bud["tol"]))
        one = COST_US.get(label, 45.0) * 1e-6 * steps
        out[label] = {"run": one, "total": one * runs * len(bud["rotors"])}
    return out


def fault_scenario(eta: float, rotor: int = 0, overrides: dict | None = None, *,
                   after: float = 60.0, noise: bool = True, base: str = "paper-fault",
                   sets: dict | None = None) -> Scenario:
    """``base`` with the fault at efficiency ``eta`` on ``rotor``, ``after`` seconds of
    flight after the fault starts, and (``noise``) the paper's attitude noise from t = 0.
    ``sets`` (a study's ``--set``) apply first; the configuration's ``overrides``, the
    noise, the fault and the window take precedence over them."""
    from hycosim.studies.scenario import load_scenario

    over = {**(sets or {}), **(overrides or {})}
    if noise:
        over.update({"disturbance.noise_sigma": load_scenario("paper-noise").disturbance
                     .noise_sigma, "disturbance.noise_start": 0.0})
    sc = load_scenario(base, over)
    ft = sc.fault[0]
    return replace(sc, fault=(replace(ft, eta=float(eta), rotor=int(rotor)),),
                   duration=round((ft.t_start + after) / sc.dt) * sc.dt)


def survival(sc: Scenario, controller: str, seeds) -> dict:
    """Run ``sc`` for every seed (one fleet); the share of seeds whose vehicles all kept
    control, and each seed's first vehicle loss."""
    from hycosim.studies.simulation import simulate_seeds

    runs, _ = simulate_seeds(sc, seeds, controller)
    losses = []
    for (_, s), seed in zip(runs, seeds, strict=True):
        if s["status"] == "failed":
            losses.append({"seed": seed, "t": s["error"]["t"], "reason": "run failed: "
                           + s["error"]["message"].splitlines()[0]})
            continue
        v = sorted(s["loss"]["vehicle"], key=lambda c: c["t"])
        if v:
            losses.append({"seed": seed, "agent": v[0]["agent"], "t": v[0]["t"],
                           "reason": v[0]["reason"]})
    n = len(list(seeds))
    return {"eta": float(sc.fault[0].eta), "p_survive": (n - len(losses)) / n,
            "losses": losses}


def smallest_surviving_eta(controller: str, overrides: dict, rotor: int, seeds,
                           bracket=(0.6, 0.9), tol: float = 1e-3, after: float = 60.0,
                           sets: dict | None = None, survive=None, on_point=None) -> dict:
    """Bisect the smallest eta at which every seed survives, to ``tol``.

    Returns ``eta_min`` (the smallest surviving eta found; None if even ``bracket[1]``
    loses a seed, ``bracket[0]`` if that survives: the limit is below the bracket) and
    ``points``, the survival of every eta evaluated. ``survive(sc, controller, seeds)``
    replaces :func:`survival` (e.g. to run it in a pool); ``on_point(point)`` hears of
    every evaluated eta.
    """
    seeds = list(seeds)
    lo, hi = map(float, bracket)

    def run(eta):
        point = (survive or survival)(fault_scenario(eta, rotor, overrides, after=after,
                                                     sets=sets), controller, seeds)
        if on_point is not None:
            on_point(point)
        return point

    points = [run(hi)]
    if points[-1]["p_survive"] < 1.0:
        return {"eta_min": None, "points": points, "note": f"loses a seed at {hi}"}
    points.append(run(lo))
    if points[-1]["p_survive"] == 1.0:
        return {"eta_min": lo, "points": points, "note": f"survives at {lo}: below the bracket"}
    for _ in range(math.ceil(math.log2((hi - lo) / tol))):
        mid = round(0.5 * (lo + hi), 6)
        points.append(run(mid))
        if points[-1]["p_survive"] == 1.0:
            hi = mid
        else:
            lo = mid
    return {"eta_min": hi, "eta_lost": lo, "points": sorted(points, key=lambda p: p["eta"])}


def fault_experiment(out: str | Path | None = None, *, quick: bool = False,
                     budget: str | None = None, configs=CONFIGS, rotors=None,
                     sets: dict | None = None, figure: str | Path | None = None,
                     pool=None, on_envelope=None, on_point=None) -> dict:
    """The envelope of every configuration for the rotor worst for yaw and another one,
    with the three limits; writes ``fault_envelope_noise.json`` and the figure
    (``figure``, default ``out/fig_fault_envelope_noise.png``) into ``out`` when given.

    ``budget`` names one of :data:`BUDGETS` (default ``full``; ``quick=True`` is
    ``quick``). Full: 20 seeds, 60 s after the fault, ``tol`` 1e-3, rotors 0 and 1, all
    five configurations. ``rotors`` overrides the budget's. ``sets`` (a study's
    ``--set``) apply to every run beneath each configuration's own keys. ``pool`` (a
    :class:`concurrent.futures.Executor`) runs the envelopes' runs side by side (a
    thread here drives each bisection); ``on_envelope(envelope)`` is called as each one
    is done, ``on_point(label, rotor, point)`` as each run is.
    """
    from hycosim.automaton.exceptions import ParameterError
    from hycosim.components.quadrotor.plant import QuadrotorParams, hover_thrust
    from hycosim.components.quadrotor.trim import fault_limits
    from hycosim.studies.builder import controllers
    from hycosim.studies.output import write_json

    name = budget if budget is not None else "quick" if quick else "full"
    if name not in BUDGETS:
        raise ParameterError(f"`budget` must be one of {', '.join(BUDGETS)}; got {name!r}.")
    bud = BUDGETS[name]
    seeds = range(1, bud["seeds"] + 1)
    after, tol = bud["after"], bud["tol"]
    if bud["configs"] is not None:
        configs = [c for c in configs if c[0] in bud["configs"]]
    sc = fault_scenario(0.8, 0, {"controller.offset_free": True}, sets=sets)
    params = QuadrotorParams(**{k: getattr(sc.plant, k)
                                for k in ("m", "Ixx", "Iyy", "Izz", "l", "C", "t_max", "g")})
    _, tube, tau, _ = controllers(sc, params)
    limits = fault_limits(params, tau, tube.kz)
    # The old tube's limit in closed form: its nominal input had to hold the yaw trim
    # C (m g / 4)(1/eta - 1) of the faulty rotor inside the tightened yaw bound.
    yaw_bound, yaw_margin = float(tau[2]), float(tube.kz[2])
    per_rotor = params.C * hover_thrust(params) / 4.0
    closed = {"yaw_bound_Nm": yaw_bound, "yaw_margin_Nm": yaw_margin,
              "yaw_per_rotor_Nm": per_rotor,
              "tightened": 1.0 / (1.0 + (yaw_bound - yaw_margin) / per_rotor),
              "box": 1.0 / (1.0 + yaw_bound / per_rotor),
              "physical": hover_thrust(params) / (4.0 * params.t_max)}
    # Every rotor of the x500's plus layout has the same yaw lever C (|M[3, k]| = C), so
    # each is "worst for yaw"; rotor 0 and rotor 1 differ in spin direction and axis.
    rotors = list(bud["rotors"] if rotors is None else rotors)
    t0 = time.perf_counter()
    res = {"budget": name, "seeds": len(seeds), "after_fault_s": after, "tol": tol,
           "quick": name == "quick", "sets": dict(sets or {}),
           "noise_sigma": sc.disturbance.noise_sigma, "agent": sc.fault[0].agent,
           "t_fault_s": sc.fault[0].t_start, "limits": limits, "closed_form": closed,
           "before_fix": BEFORE_FIX, "envelopes": []}
    jobs = []
    for rotor in rotors:
        for label, ctrl, over, (lo, hi) in configs:
            if isinstance(lo, str):
                lo = round(limits[rotor][lo] - BELOW, 4)
            jobs.append((label, ctrl, over, rotor, (lo, hi), seeds, tol, after, sets))
    drivers = None
    if pool is not None:
        from concurrent.futures import ThreadPoolExecutor

        def survive(sc, ctrl, seeds):
            return pool.submit(survival, sc, ctrl, seeds).result()

        drivers = ThreadPoolExecutor(len(jobs) or 1)
        pending = [drivers.submit(_envelope, *j, survive=survive, on_point=on_point)
                   for j in jobs]
    else:
        pending = jobs
    for job in pending:
        env = job.result() if pool is not None else _envelope(*job, on_point=on_point)
        res["envelopes"].append(env)
        res["wall_time_s"] = time.perf_counter() - t0
        if on_envelope is not None:
            on_envelope(env)
        if out is not None:  # after every envelope: a long run shows its progress
            Path(out).mkdir(parents=True, exist_ok=True)
            write_json(Path(out) / "fault_envelope_noise.json", res)
    if drivers is not None:
        drivers.shutdown()
    res["wall_time_s"] = time.perf_counter() - t0
    if out is not None:
        out = Path(out)
        res["figure"] = str(plot_fault_envelope(
            res, out / "fig_fault_envelope_noise.png" if figure is None else figure))
        write_json(out / "fault_envelope_noise.json", res)
    return res


def _envelope(label, ctrl, over, rotor, bracket, seeds, tol, after, sets, survive=None,
              on_point=None) -> dict:
    """One configuration's envelope (a job of :func:`fault_experiment`)."""
    t1 = time.perf_counter()
    env = smallest_surviving_eta(
        ctrl, over, rotor, seeds, bracket, tol, after, sets, survive,
        None if on_point is None else lambda p: on_point(label, rotor, p))
    return {"label": label, "controller": ctrl, "overrides": over, "rotor": rotor,
            "bracket": list(bracket), **env, "wall_time_s": time.perf_counter() - t1}


def plot_fault_envelope(res: dict, path: str | Path, title: str | None = None) -> Path:
    """The envelope of each configuration as a row: every evaluated efficiency, coloured
    by the share of seeds that kept their vehicles, the bisected interval between the
    last loss and the smallest survival, and the physical, box and tightened limits as
    vertical lines (a row per configuration and rotor)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    envs = res["envelopes"]
    rotors = sorted({e["rotor"] for e in envs})
    fig, ax = plt.subplots(figsize=(10, 1.2 + 0.55 * len(envs)))
    lim = res["limits"][rotors[0]]
    for name, col, ls in (("physical", "k", "-"), ("box", "tab:red", "--"),
                          ("tightened", "tab:purple", ":")):
        if lim[name] is not None:
            ax.axvline(lim[name], color=col, ls=ls, lw=1.3,
                       label=f"{name} limit eta = {lim[name]:.4f}")
    cmap = plt.get_cmap("RdYlGn")
    sc = None
    labels = []
    before = False
    for k, e in enumerate(envs):
        y = len(envs) - 1 - k
        labels.append((y, e["label"] + (f", rotor {e['rotor']}" if len(rotors) > 1 else "")))
        pts = e["points"]
        if e["eta_min"] is not None and e.get("eta_lost") is not None:
            ax.plot([e["eta_lost"], e["eta_min"]], [y, y], color="0.2", lw=5, alpha=0.35,
                    solid_capstyle="butt")
        sc = ax.scatter([p["eta"] for p in pts], [y] * len(pts),
                        c=[p["p_survive"] for p in pts], cmap=cmap, vmin=0, vmax=1, s=28,
                        edgecolors="k", linewidths=0.5, zorder=3)
        tag = ("loses a seed at the bracket's top" if e["eta_min"] is None else
               f"eta_min = {e['eta_min']:.4g}" + (" (bracket's bottom)" if
                                                    e.get("eta_lost") is None else ""))
        at = e["eta_min"] if e["eta_min"] is not None else max(p["eta"] for p in pts)
        ax.annotate(tag, (at, y), xytext=(4, 6), textcoords="offset points", fontsize=7.5)
        old = res.get("before_fix", {}).get(e["controller"])
        if old is not None and e["overrides"].get("controller.offset_free"):
            ax.plot(old, y, "x", color="tab:purple", ms=8, mew=1.5,
                    label=None if before else "lost control before the D22 fix (recorded)")
            before = True
    ax.set_yticks([y for y, _ in labels], [t for _, t in labels], fontsize=8)
    ax.set_ylim(-0.7, len(envs) - 0.3)
    lo = min(min(p["eta"] for e in envs for p in e["points"]), lim["physical"])
    hi = max(max(p["eta"] for e in envs for p in e["points"]), lim["tightened"] or 0.0)
    ax.set_xlim(lo - 0.02, hi + 0.05)
    ax.set_xlabel("efficiency eta of the faulty rotor (delivered / commanded thrust)")
    ax.grid(alpha=0.3, axis="x")
    if sc is not None:
        cb = fig.colorbar(sc, ax=ax, pad=0.01, fraction=0.04)
        cb.set_label("share of seeds keeping every vehicle", fontsize=8)
    ax.legend(fontsize=7.5, loc="upper center", bbox_to_anchor=(0.5, -0.13 - 0.25 / len(envs)),
              ncol=2)
    ax.set_title(title or (
        f"Fig. 13: fault envelope under the paper's noise (sigma = {res['noise_sigma']} "
        f"rad/s^2), rotor {', '.join(map(str, rotors))} of agent {res['agent']} from t = "
        f"{res['t_fault_s']:g} s\n{res['seeds']} seeds, {res['after_fault_s']:g} s after the "
        f"fault, bisected to {res['tol']:g}; grey: between the last loss and the smallest "
        f"survival"), fontsize=9)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


if __name__ == "__main__":  # pragma: no cover - the experiment from the command line
    import json
    import sys

    r = fault_experiment(sys.argv[1] if len(sys.argv) > 1 else "runs/fault-envelope",
                         budget=next((b for b in BUDGETS if f"--{b}" in sys.argv), None))
    print(json.dumps({"wall_time_s": r["wall_time_s"], "limits": r["limits"][:2],
                      "eta_min": [(e["label"], e["rotor"], e["eta_min"])
                                  for e in r["envelopes"]]}, indent=1))
