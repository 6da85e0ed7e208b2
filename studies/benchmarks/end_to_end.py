"""Large fleets end to end: the whole ``hycosim run`` against its stepping, and the
cost of the constrained (QP) agent-steps.

``--cli`` (default): for each N, the ring scenario of ``scaling.py`` (paper-noise's
controller, noise and the constant push from t = 0, a leader every 16 agents)
written to a TOML file and run as ``hycosim run FILE --no-figures`` in a child
process under ``/usr/bin/time -v`` (where there is one): the command's wall time
inside ``main`` (after the imports) and the process's, the stepping time the
summary reports (``wall_time_s``, the master's loop), their ratio, and the peak
resident memory. Rounds interleave the sizes, so a slow spell of this shared
machine hits every N alike; the medians are reported, with every round's ratio.

``--qp N``: in ONE process, N agents on the ring flying paper-maneuver's circle
(its controller, observer, estimator gain and disturbance, from t = 0: some
14 % of the agent-steps on the QP path) against the same fleet hovering with paper-noise's
disturbance (about 0.3 %), interleaved rounds: the cost per agent-step of each,
their ratio and the QP share.

    python studies/benchmarks/end_to_end.py [--sizes 4,64,1024,4096,16384]
        [--duration 2] [--rounds 3] [--extra-args="--record-every 10"] [--no-bytecode]
    python studies/benchmarks/end_to_end.py --qp 1024 [--duration 2] [--rounds 3] [--sine 1]
    python studies/benchmarks/end_to_end.py --phases 4096 [--duration 2] [--rounds 5]

``--phases N``: the phases of one run (loading, building, stepping, the summary, the
trace's and the summary's writing) timed in one process, interleaved rounds, and the
imports in fresh processes; the ratio of their sum to the stepping.

Aims (issue 27): the whole command at most 2x its stepping at 4096 agents; 16384
agents for 2 s under 60 s and 4 GB; with 14 % of the agent-steps on the QP path,
at most 1.5x the unconstrained cost per agent-step.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
#: Whether the child processes may write and use bytecode caches (``--no-bytecode``: not).
BYTECODE = True


def ring_toml(n: int, duration: float, maneuver: bool = False, sine: float = 1.0) -> str:
    """The N-agent ring scenario as TOML (slots on a square grid 1.5 m apart); ``sine``
    scales the maneuver's sinusoidal torque disturbance (and so the QP share)."""
    side = int(n ** 0.5 + 0.999)
    offsets = [[-1.5 * (i // side), 1.5 * (i % side), 0.0] for i in range(n)]
    leaders = list(range(0, n, 16)) if n > 4 else [0]
    base = "paper-maneuver" if maneuver else "paper-noise"
    text = (f'name = "ring{n}{"-maneuver" if maneuver else ""}"\nduration = {duration}\n'
            f'[formation]\nagents = {n}\ntopology = "ring"\nleaders = {leaders}\n'
            f'offsets = {offsets}\n')
    if maneuver:  # paper-maneuver's circle, estimator, observer and disturbance, from t = 0
        text += ('estimator_gain = 20.0\nobserver_bandwidth = 2.0\n[reference]\n'
                 'kind = "circle"\nradius = 3.0\nperiod = 10.0\naltitude = 2.0\n'
                 '[disturbance]\nnoise_sigma = [1.0, 1.0, 0.1]\nnoise_start = 0.0\n'
                 'constant = [0.3, -0.2, 0.0]\nconstant_start = 0.0\n'
                 f'sine_amplitude = {[5.0 * sine, 5.0 * sine, 0.75 * sine]}\n'
                 'sine_frequency = [1.0, 0.8, 0.5]\n'
                 'sine_start = 0.0\ntube_noise_bound = [3.0, 3.0, 0.3]\n')
    else:  # paper-noise's disturbance from t = 0
        text += ('[disturbance]\nnoise_sigma = [1.0, 1.0, 0.1]\nnoise_start = 0.0\n'
                 'constant = [0.3, -0.2, 0.0]\nconstant_start = 0.0\n')
    return f"# written by studies/benchmarks/end_to_end.py (base: {base})\n" + text


def cli_once(n: int, duration: float, tmp: Path, extra: list[str]) -> dict:
    path = tmp / f"ring{n}.toml"
    if not path.exists():
        path.write_text(ring_toml(n, duration))
    out = tmp / f"out{n}"
    code = ("import json, sys, time; t = time.perf_counter(); "
            "from hycosim.studies.cli import main; "
            "t1 = time.perf_counter(); "
            f"rc = main(['run', {str(path)!r}, '--no-figures', '--force', '--out', "
            f"{str(out)!r}, *{extra!r}]); t2 = time.perf_counter(); "
            f"s = json.load(open({str(out / 'summary.json')!r})); "
            "print('RESULT', json.dumps({'rc': rc, 'imports_s': t1 - t, 'command_s': t2 - t1, "
            "'stepping_s': s['wall_time_s'], 'steps': s['steps'], 'solver': s['solver']}))")
    timer = shutil.which("time") and Path("/usr/bin/time").is_file()
    cmd = (["/usr/bin/time", "-v"] if timer else []) + [sys.executable, "-c", code]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    if BYTECODE:  # as an installed hycosim runs: compiled once, not at every start
        env.pop("PYTHONDONTWRITEBYTECODE", None)
    t0 = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=env)
    wall = time.perf_counter() - t0
    line = [ln for ln in res.stdout.splitlines() if ln.startswith("RESULT")]
    if not line:
        sys.exit(f"N = {n} failed:\n{res.stderr[-3000:]}")
    r = json.loads(line[0][7:])
    rss = [ln for ln in res.stderr.splitlines() if "Maximum resident set size" in ln]
    r.update(agents=n, process_s=round(wall, 3),
             peak_rss_MB=round(int(rss[0].split()[-1]) / 1024, 1) if rss else None,
             trace_npz_MB=round((out / "trace.npz").stat().st_size / 2 ** 20, 1),
             ratio_command_to_stepping=round(r["command_s"] / r["stepping_s"], 3),
             ratio_process_to_stepping=round(wall / r["stepping_s"], 3),
             us_per_agent_step=round(1e6 * r["stepping_s"] / (n * r["steps"]), 3))
    return r


def cli(sizes: list[int], duration: float, rounds: int, extra: list[str]) -> dict:
    runs: dict[int, list[dict]] = {n: [] for n in sizes}
    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        cli_once(min(sizes), duration, Path(tmp), extra)  # warm-up: bytecode, kernels
        for _ in range(rounds):  # interleaved: a slow spell hits every size alike
            for n in sizes:
                runs[n].append(cli_once(n, duration, Path(tmp), extra))
    rows = []
    for rs in runs.values():
        med = sorted(rs, key=lambda r: r["ratio_command_to_stepping"])[len(rs) // 2]
        rows.append({**med, "ratio_command_to_stepping_all":
                     [r["ratio_command_to_stepping"] for r in rs],
                     "peak_rss_MB": max(r["peak_rss_MB"] or 0 for r in rs)})
    return {"flight_s": duration, "extra_args": extra, "sizes": rows,
            "load_average": [round(load, 2), round(os.getloadavg()[0], 2)], "bytecode": BYTECODE}


def qp_share(n: int, duration: float, rounds: int, sine: float = 1.0) -> dict:
    """Cost per agent-step with paper-maneuver's share of QP steps against a nearly
    unconstrained fleet, both in this process."""
    from hycosim.automaton import Master
    from hycosim.studies.builder import build, solver_counts
    from hycosim.studies.scenario import load_scenario

    with tempfile.TemporaryDirectory() as tmp:
        scs = {}
        for kind in ("maneuver", "unconstrained"):
            p = Path(tmp) / f"{kind}.toml"
            p.write_text(ring_toml(n, duration, maneuver=kind == "maneuver", sine=sine))
            scs[kind] = load_scenario(str(p))
    out: dict = {k: {"us_per_agent_step_all": []} for k in scs}
    for _ in range(rounds):
        for kind, sc in scs.items():
            d, info = build(sc, layout="fleet")
            m = Master(d, sc.dt, record=info.record, progress=False)
            t0 = time.perf_counter()
            m.run(sc.duration)
            run = time.perf_counter() - t0
            steps = int(round(sc.duration / sc.dt))
            c = solver_counts(info.controllers)
            out[kind]["us_per_agent_step_all"].append(round(1e6 * run / (n * steps), 3))
            out[kind]["qp_share"] = round(c["qp"] / c["solves"], 4)
            out[kind]["fallbacks"] = c["fallbacks"]
    ratios = [a / b for a, b in zip(out["maneuver"]["us_per_agent_step_all"],
                                    out["unconstrained"]["us_per_agent_step_all"], strict=True)]
    for v in out.values():
        v["us_per_agent_step"] = sorted(v["us_per_agent_step_all"])[rounds // 2]
    return {"agents": n, "flight_s": duration, "sine_scale": sine, **out,
            "ratio_maneuver_to_unconstrained": round(sorted(ratios)[rounds // 2], 3),
            "ratio_all": [round(r, 3) for r in ratios], "aim": 1.5}


def phases(n: int, duration: float, rounds: int, extra: list[str]) -> dict:
    """The phases of ``hycosim run`` at N agents, in ONE process (interleaved rounds,
    medians): scenario loading, building, stepping, the summary, writing the trace and
    the summary; and the imports, timed in fresh processes. The command's ratio to its
    stepping then follows from the medians, less exposed to a slow spell than whole
    commands are."""
    import statistics

    from hycosim.automaton import Master
    from hycosim.studies import metrics, simulation
    from hycosim.studies.builder import build
    from hycosim.studies.output import write_json
    from hycosim.studies.scenario import load_scenario

    dtype = "float32" if "--float32" in extra else "float64"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    if BYTECODE:
        env.pop("PYTHONDONTWRITEBYTECODE", None)
    imp = ("import time; t = time.perf_counter(); import hycosim.studies.cli, hycosim.studies.run, "
           "hycosim.studies.builder, hycosim.studies.scenario, hycosim.automaton, "
           "hycosim.studies.output; "
           "print(time.perf_counter() - t)")
    times: dict[str, list[float]] = {k: [] for k in ("imports", "load", "build", "stepping",
                                                     "summary", "write_trace", "write_json")}
    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"ring{n}.toml"
        path.write_text(ring_toml(n, duration))
        subprocess.run([sys.executable, "-c", imp], env=env, capture_output=True)  # warm-up
        for r in range(rounds):
            out = subprocess.run([sys.executable, "-c", imp], env=env, capture_output=True,
                                 text=True, check=True)
            times["imports"].append(float(out.stdout.split()[-1]))
            t0 = time.perf_counter()
            sc = load_scenario(str(path))
            t1 = time.perf_counter()
            d, info = build(sc, layout="fleet")
            m = Master(d, sc.dt, record=info.record, progress=False, record_dtype=dtype)
            t2 = time.perf_counter()
            tr = m.run(sc.duration)
            t3 = time.perf_counter()
            tr = simulation.agent_trace(tr, "fleet", n, slice(0, n), False)
            simulation.label_signals(tr, n)
            summary = metrics.summarize(sc, tr, info, t3 - t2)
            t4 = time.perf_counter()
            tr.save(Path(tmp) / f"trace{r}", "npz")
            t5 = time.perf_counter()
            write_json(Path(tmp) / f"summary{r}.json", summary)
            t6 = time.perf_counter()
            for k, v in zip(list(times)[1:], (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4,
                                               t6 - t5), strict=True):
                times[k].append(v)
            (Path(tmp) / f"trace{r}.npz").unlink()
            del tr, d, m, info
    med = {k: round(statistics.median(v), 4) for k, v in times.items()}
    rest = sum(v for k, v in med.items() if k != "stepping")
    return {"agents": n, "flight_s": duration, "dtype": dtype, "median_s": med,
            "all_s": {k: [round(x, 4) for x in v] for k, v in times.items()},
            "ratio_command_to_stepping": round((rest + med["stepping"]) / med["stepping"], 3),
            "ratio_without_trace_write": round((rest - med["write_trace"] + med["stepping"])
                                               / med["stepping"], 3),
            "load_average": [round(load, 2), round(os.getloadavg()[0], 2)]}


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="4,64,1024,4096,16384")
    ap.add_argument("--duration", type=float, default=2.0)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--extra-args", default="", help="more `hycosim run` options")
    ap.add_argument("--qp", type=int, help="the QP-share measurement at N agents")
    ap.add_argument("--sine", type=float, default=1.0,
                    help="with --qp: scale of the maneuver's sine disturbance (QP share)")
    ap.add_argument("--phases", type=int, metavar="N",
                    help="the run's phases at N agents, in one process (see phases())")
    ap.add_argument("--no-bytecode", action="store_true",
                    help="keep PYTHONDONTWRITEBYTECODE if set (every start compiles hycosim)")
    args = ap.parse_args(argv)
    global BYTECODE
    BYTECODE = not args.no_bytecode
    if args.qp:
        res = qp_share(args.qp, args.duration, args.rounds, args.sine)
    elif args.phases:
        res = phases(args.phases, args.duration, args.rounds, args.extra_args.split())
    else:
        res = cli([int(v) for v in args.sizes.split(",")], args.duration, args.rounds,
                  args.extra_args.split())
    print(json.dumps(res, indent=1))
    return res


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    main()
