"""The fault envelope as an experiment (issue 24): each controller's smallest surviving
rotor efficiency, bisected under the paper's noise over many seeds, against the three
analytic limits (physical, box, tightened) of
:func:`components.quadrotor.trim.fault_limits`.

For one configuration (controller, offset-free or not, allocation) and one faulty
rotor, a run is ``paper-fault`` with the paper's attitude noise (``paper-noise``'s
``noise_sigma``, from t = 0) and the fault's ``eta``; all seeds run as one fleet
(:func:`studies.run.simulate_seeds`). A seed survives when no vehicle of its formation
loses control (a formation loss does not count: the vehicles fly). The smallest
surviving eta is bisected with the invariant "every seed survives at ``hi``, not every
seed at ``lo``", to ``tol``. Every evaluated eta is a point of the survival
probability curve drawn by :func:`plot_fault_envelope`.

:func:`fault_experiment` is what the study calls; ``quick=True`` keeps it under a
minute (fewer seeds, shorter runs, a coarser tolerance, one rotor).
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from pathlib import Path


__all__ = ["CONFIGS", "fault_experiment", "fault_scenario", "plot_fault_envelope",
           "smallest_surviving_eta", "survival"]

#: The configurations of the envelope: (label, controller, scenario overrides, bracket).
CONFIGS = (
    ("MPC, offset-free", "mpc", {"controller.offset_free": True}, (0.60, 0.90)),
    ("tube, offset-free", "tube", {"controller.offset_free": True}, (0.60, 0.90)),
    ("hybrid, offset-free", "hybrid", {"controller.offset_free": True}, (0.60, 0.90)),
    ("hybrid, allocation (known eta)", "hybrid", {"controller.allocation": "known"},
     (0.50, 0.80)),
    ("hybrid, allocation (estimated eta)", "hybrid", {"controller.allocation": "estimated"},
     (0.50, 0.80)),
)


def fault_scenario(eta: float, rotor: int = 0, overrides: dict | None = None, *,
                   after: float = 60.0, noise: bool = True, base: str = "paper-fault") -> dict:
    """``base`` with the fault at efficiency ``eta`` on ``rotor``, ``after`` seconds of
    flight after the fault starts, and (``noise``) the paper's attitude noise from t = 0."""
    from studies.scenario import load_scenario

    over = dict(overrides or {})
    if noise:
        over.update({"disturbance.noise_sigma": load_scenario("paper-noise").disturbance
                     .noise_sigma, "disturbance.noise_start": 0.0})
    sc = load_scenario(base, over)
    ft = sc.fault[0]
    return replace(sc, fault=(replace(ft, eta=float(eta), rotor=int(rotor)),),
                   duration=round((ft.t_start + after) / sc.dt) * sc.dt)


def survival(sc: dict, controller: str, seeds) -> dict:
    """Run ``sc`` for every seed (one fleet); the share of seeds whose vehicles all kept
    control, and each seed's first vehicle loss."""
    from studies.run import simulate_seeds

    runs, _ = simulate_seeds(sc, seeds, controller)
    losses = []
    for (_, s), seed in zip(runs, seeds):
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
                           bracket=(0.6, 0.9), tol: float = 1e-3, after: float = 60.0
                           ) -> dict:
    """Bisect the smallest eta at which every seed survives, to ``tol``.

    Returns ``eta_min`` (the smallest surviving eta found; None if even ``bracket[1]``
    loses a seed, ``bracket[0]`` if that survives: the limit is below the bracket) and
    ``points``, the survival of every eta evaluated.
    """
    seeds = list(seeds)
    lo, hi = map(float, bracket)

    def run(eta):
        return survival(fault_scenario(eta, rotor, overrides, after=after), controller, seeds)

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
                     configs=CONFIGS, rotors=None) -> dict:
    """The envelope of every configuration for the rotor worst for yaw and another one,
    with the three limits; writes ``fault_envelope_noise.json`` and
    ``fig_fault_envelope_noise.png`` into ``out`` when given.

    Full: 20 seeds, 60 s after the fault, ``tol`` 1e-3, rotors 0 and 1. ``quick``: 3
    seeds, 10 s after the fault, ``tol`` 0.02, rotor 0, three configurations.
    """
    from components.quadrotor.plant import QuadrotorParams
    from components.quadrotor.trim import fault_limits
    from studies.builder import controllers
    from studies.output import write_json

    seeds = range(1, 4) if quick else range(1, 21)
    after, tol = (10.0, 0.02) if quick else (60.0, 1e-3)
    if quick:
        configs = configs[1:4]
    sc = fault_scenario(0.8, 0, {"controller.offset_free": True})
    params = QuadrotorParams(**{k: getattr(sc.plant, k) for k in ("m", "Ixx", "Iyy", "Izz", "l",
                                                                   "C", "t_max", "g")})
    _, tube, tau, _ = controllers(sc, params)
    limits = fault_limits(params, tau, tube.kz)
    # Every rotor of the x500's plus layout has the same yaw lever C (|M[3, k]| = C), so
    # each is "worst for yaw"; rotor 0 and rotor 1 differ in spin direction and axis.
    rotors = ([0] if quick else [0, 1]) if rotors is None else list(rotors)
    t0 = time.perf_counter()
    res = {"seeds": len(seeds), "after_fault_s": after, "tol": tol, "quick": quick,
           "noise_sigma": sc.disturbance.noise_sigma, "agent": sc.fault[0].agent,
           "limits": limits, "envelopes": []}
    for rotor in rotors:
        for label, ctrl, over, bracket in configs:
            t1 = time.perf_counter()
            env = smallest_surviving_eta(ctrl, over, rotor, seeds, bracket, tol, after)
            res["envelopes"].append({"label": label, "controller": ctrl, "overrides": over,
                                     "rotor": rotor, **env,
                                     "wall_time_s": time.perf_counter() - t1})
            res["wall_time_s"] = time.perf_counter() - t0
            if out is not None:  # after every envelope: a long run shows its progress
                Path(out).mkdir(parents=True, exist_ok=True)
                write_json(Path(out) / "fault_envelope_noise.json", res)
    if out is not None:
        out = Path(out)
        res["figure"] = str(plot_fault_envelope(res, out / "fig_fault_envelope_noise.png"))
    return res


def plot_fault_envelope(res: dict, path: str | Path) -> Path:
    """Survival probability against eta per configuration (a panel per rotor), with the
    physical, box and tightened limits as vertical lines."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rotors = sorted({e["rotor"] for e in res["envelopes"]})
    fig, axes = plt.subplots(1, len(rotors), figsize=(6.4 * len(rotors), 4.4), squeeze=False,
                             sharey=True)
    styles = ("o-", "s-", "^-", "D-", "v-", "x-")
    for ax, rotor in zip(axes[0], rotors):
        lim = res["limits"][rotor]
        for name, col, ls in (("physical", "k", "-"), ("box", "tab:red", "--"),
                              ("tightened", "tab:purple", ":")):
            if lim[name] is not None:
                ax.axvline(lim[name], color=col, ls=ls, lw=1.2,
                           label=f"{name} limit {lim[name]:.4f}")
        for i, e in enumerate(e for e in res["envelopes"] if e["rotor"] == rotor):
            pts = e["points"]
            tag = "none" if e["eta_min"] is None else f"{e['eta_min']:.3f}"
            ax.plot([p["eta"] for p in pts], [p["p_survive"] for p in pts], styles[i % 6],
                    ms=4, lw=1, label=f"{e['label']}: eta_min {tag}")
        ax.set_xlabel(f"efficiency eta of rotor {rotor} (agent {res['agent']})")
        ax.set_title(f"rotor {rotor}: {res['seeds']} seeds, {res['after_fault_s']:g} s after "
                     f"the fault, noise {res['noise_sigma']}", fontsize=9)
        ax.set_ylim(-0.05, 1.05)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="center right")
    axes[0][0].set_ylabel("survival probability (no vehicle loss)")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


if __name__ == "__main__":  # pragma: no cover - the experiment from the command line
    import json
    import sys

    r = fault_experiment(sys.argv[1] if len(sys.argv) > 1 else "runs/fault-envelope",
                         quick="--quick" in sys.argv)
    print(json.dumps({"wall_time_s": r["wall_time_s"], "limits": r["limits"][:2],
                      "eta_min": [(e["label"], e["rotor"], e["eta_min"])
                                  for e in r["envelopes"]]}, indent=1))
