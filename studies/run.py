"""``hycosim run``: one scenario, one controller; trace, summary and figures."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from automaton import Master, Trace

__all__ = ["register", "simulate_scenario", "summarize", "save_run"]


def register(sub) -> None:
    from .scenario import builtin_scenarios

    p = sub.add_parser("run", help="run a scenario", description=__doc__.splitlines()[0].replace("``", ""))
    p.add_argument("scenario", nargs="?", default="paper-noise",
                   help=f"built-in ({', '.join(builtin_scenarios())}) or a .toml file")
    p.add_argument("--controller", choices=("hybrid", "mpc", "tube", "pid", "pid-attitude"))
    p.add_argument("--plant", default=None, help="python (default) | fmu | PATH.fmu")
    p.add_argument("--duration", type=float)
    p.add_argument("--seed", type=int)
    p.add_argument("--out", default="runs/latest")
    p.add_argument("--no-figures", action="store_true")
    p.add_argument("--layout", choices=("fleet", "agents"), default="fleet",
                   help="fleet: one block per stage for all agents (default); agents: one "
                        "block per stage and agent, the readable reference")
    p.add_argument("--animate", action="store_true",
                   help="also write OUT/animation.gif (see hycosim animate)")
    p.set_defaults(func=_cli)


def _cli(args) -> int:
    from automaton.exceptions import ParameterError

    from .scenario import load_scenario

    over = {}
    if args.duration is not None:
        over["duration"] = args.duration
    if args.seed is not None:
        over["seed"] = args.seed
    if args.plant == "python":
        over["plant.kind"] = "python"
    elif args.plant == "fmu":
        over.update({"plant.kind": "fmu", "plant.fmu": ""})
    elif args.plant is not None:
        if not args.plant.endswith(".fmu"):
            raise ParameterError(f"`--plant` must be python, fmu or a path ending in .fmu; "
                                 f"got {args.plant!r}.")
        over.update({"plant.kind": "fmu", "plant.fmu": args.plant})
    sc = load_scenario(args.scenario, over)
    trace, summary, info = simulate_scenario(sc, args.controller,
                                             progress=sys.stderr.isatty(), layout=args.layout)
    save_run(Path(args.out), trace, summary, info, figures=not args.no_figures)
    m = summary["metrics"]
    print(f"{summary['scenario']} / {summary['controller']}: {summary['steps']} steps in "
          f"{summary['wall_time_s']:.2f} s; RMS position error {np.round(m['rms_position_error_m'], 3)} m; "
          f"switches {len(summary['switches'])}; constraint violations "
          f"{m['constraint_violations']}\nwritten to {args.out}")
    if args.animate:
        from .animate import animate_run

        print(f"animation: {animate_run(args.out, scenario=sc).path}")
    return 0


def simulate_scenario(sc: dict, controller: str | None = None, progress: bool | None = None,
                      layout: str = "fleet"):
    """Build and run the formation of ``sc``; returns (trace, summary, info).

    The trace holds per-agent signals ``agent{i}.state``, ``.f_t``, ``.torque``,
    ``.thrusts``, ``.attitude_ref``, ``.torque_cmd`` and ``.mode`` whatever the
    ``layout`` (the fleet's (K, N, k) recordings are split into agents).
    """
    from .paper.formation_diagram import build

    diagram, info = build(sc, controller=controller, layout=layout,
                          plant_blocks=fmu_plant if sc["plant"]["kind"] == "fmu" else None)
    n = sc["formation"]["agents"]
    master = Master(diagram, sc["dt"], record=info["record"], progress=progress)
    wall = time.perf_counter()
    trace = master.run(sc["duration"])
    wall = time.perf_counter() - wall
    if layout == "fleet":
        for name in [k for k in trace.signals if k != "reference"]:
            arr = trace.signals.pop(name)
            for i in range(n):
                trace.signals[f"agent{i}.{name}"] = arr[:, i]
    for i in range(n):
        if layout == "fleet":
            mode = trace.modes.get("ctrl")
            mode = None if mode is None else mode[:, i]
        else:  # a switch for one agent is a family of one: (K, 1)
            mode = trace.modes.get(f"ctrl{i}")
            mode = None if mode is None else mode.reshape(len(trace.t), -1)[:, 0]
        trace.signals[f"agent{i}.mode"] = mode.astype(float) if mode is not None else \
            np.full(len(trace.t), -1.0)
    summary = summarize(sc, trace, info, wall)
    return trace, summary, info


def fmu_plant(sc: dict, params, x0, array_ports: bool = False):
    """The formation's plant as N FMU instances (our quadrotor FMU by default)."""
    from components.quadrotor.fmu_fleet import FMUFleet

    p = sc["plant"]
    path = p["fmu"]
    if not path:
        from fmus.build import BUILD_DIR, build_fmu

        path = BUILD_DIR / f"quadrotor-fmi{p['fmu_version']}.fmu"
        if not path.is_file():
            path = build_fmu(p["fmu_version"])
    own = {k: getattr(params, k) for k in ("m", "Ixx", "Iyy", "Izz", "l", "C", "t_max", "g")} \
        if not p["fmu"] else {}
    return FMUFleet("plant", path, sc["formation"]["agents"], params, x0,
                    thrusts=p["fmu_thrusts"], states=p["fmu_states"], noise=p["fmu_noise"],
                    disturbance=p["fmu_disturbance"], initial_states=p["fmu_initial_states"],
                    parameters=own, array_ports=array_ports)


def _tube_report(info) -> dict | None:
    """The mRPI set and the tightening of the tube (all agents share the design)."""
    tube = info.get("tube")
    if tube is None:
        return None
    Z = tube.Z
    return {"s": Z.s, "alpha": Z.alpha, "eps": Z.eps, "Z_box_half_widths": Z.box().tolist(),
            "input_margin_Nm": np.atleast_1d(tube.kz).tolist(),
            "rate_margin_Nm": np.atleast_1d(tube.kdz).tolist(),
            "w_bar": tube.w_bar.tolist()}


def summarize(sc: dict, trace: Trace, info: dict, wall: float) -> dict:
    n, dt = sc["formation"]["agents"], sc["dt"]
    off, topo = info["offsets"], info["topology"]
    r = trace["reference"]
    P = np.array([trace[f"agent{i}.state"][:, :3] for i in range(n)])
    rms_pos = [float(np.sqrt(np.mean(np.sum((P[i] - r[:, :3] - off[i]) ** 2, axis=1))))
               for i in range(n)]
    rms_att, max_tau, max_dtau = [], [], []
    viol = 0
    tb, db = info["torque_bounds"], info["dtorque_bounds"]
    for i in range(n):
        x = trace[f"agent{i}.state"]
        e = x[:, 6:9] - trace[f"agent{i}.attitude_ref"]
        rms_att.append(float(np.sqrt(np.mean(np.sum(e ** 2, axis=1)))))
        # The hard bounds constrain the controller's input (the commanded torque); with a
        # rotor fault the applied torque (agent{i}.torque) differs from it on purpose.
        tau = trace[f"agent{i}.torque_cmd"]
        dtau = np.diff(tau, axis=0)
        max_tau.append(np.max(np.abs(tau), axis=0).tolist())
        max_dtau.append(np.max(np.abs(dtau), axis=0).tolist())
        viol += int(np.count_nonzero(np.any(np.abs(tau) > tb + 1e-9, axis=1)))
        if not info["controller"].startswith("pid"):  # the PID has no rate bound
            viol += int(np.count_nonzero(np.any(np.abs(dtau) > db + 1e-9, axis=1)))
    pairs = sorted({(min(i, j), max(i, j)) for i, j in topo.edge_set()})
    slot = P - off[:, None, :]
    ferr = np.array([np.linalg.norm(slot[i] - slot[j], axis=1) for i, j in pairs])
    dist = np.array([np.linalg.norm(P[i] - P[j], axis=1) for i, j in pairs])
    cv = float(np.max(np.std(dist, axis=1) / np.mean(dist, axis=1)))
    switches = []
    names = {c.name: i for i, c in enumerate(info["controllers"])}
    for j in trace.jumps:
        if j.block in names:
            agent = j.instance if info["layout"] == "fleet" else names[j.block]
            switches.append({"agent": agent, "t": round(j.t, 10), "from": j.source,
                             "to": j.target})
    tube_time = [float(np.count_nonzero(trace[f"agent{i}.mode"][:-1] == 1) * dt)
                 for i in range(n)]
    from .paper.formation_diagram import solver_counts
    plant = sc["plant"]["kind"] if sc["plant"]["kind"] == "python" else \
        f"fmu:{Path(sc['plant']['fmu']).name or 'quadrotor-fmi%d.fmu' % sc['plant']['fmu_version']}"
    return {"scenario": sc["name"], "controller": info["controller"], "plant": plant,
            "seed": sc["seed"], "agents": n, "dt": dt, "duration_s": float(trace.t[-1]),
            "steps": len(trace.t) - 1, "wall_time_s": wall,
            "bounds": {"torque_Nm": tb.tolist(), "dtorque_Nm": db.tolist()},
            "metrics": {"rms_position_error_m": rms_pos, "rms_attitude_error_rad": rms_att,
                        "max_abs_torque_Nm": max_tau, "max_abs_dtorque_Nm": max_dtau,
                        "constraint_violations": viol,
                        "formation_rms_error_m": float(np.sqrt(np.mean(ferr ** 2))),
                        "inter_agent_distance_cv": cv},
            "switches": switches, "time_in_tube_s": tube_time,
            "topologies": info["law"].log.summary() if info.get("law") is not None else [],
            "tube": _tube_report(info),
            "layout": info["layout"], "solver": solver_counts(info["controllers"])}


def save_run(out: Path, trace: Trace, summary: dict, info: dict, figures: bool = True) -> None:
    out.mkdir(parents=True, exist_ok=True)
    trace.save_npz(out / "trace.npz")
    trace.save_csv(out / "trace.csv")
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    if figures:
        from .figures import run_figures
        run_figures(out / "figures", trace, summary, info)
