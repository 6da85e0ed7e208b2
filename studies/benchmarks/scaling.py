"""Scaling of the closed loop with the number of agents.

For each N: the paper-noise closed loop with the hybrid controller on a ring
topology (a leader every 16 agents, so the far side of a long ring does not drift
out of its slot), noise and the constant push on from t = 0, 2 s
simulated, every signal of ``hycosim run`` recorded. Reported per N: the
fleet diagram's build time, its cost per agent-step, the same fleet with its
blocks' numpy paths instead of the compiled kernels (``kernel_speedup``), the
per-agent diagram's cost where it is affordable (N <= ``--agents-max``) with
the ratio of the two (``fleet_speedup``), each baseline in the same process as
the fleet it is compared with, and the peak memory of the process.
The fleet runs ``--repeat`` times in each process and the median run is kept;
``--rounds`` processes per N, interleaved over the sizes so that a slow spell
of this shared machine hits every N alike, give the reported median (each
round's cost is listed beside it, and the load average at the start and end). The
costs are CPU time of the process (``cpu_us_per_agent_step``, the median's key and the
aims') and wall time (``us_per_agent_step``), which on a shared machine also counts the
time the process waits for a core.
Each N runs in a fresh process so its peak memory is its own, with OpenBLAS's idle
threads waiting as ``hycosim`` has them wait (``OPENBLAS_THREAD_TIMEOUT``, unless set:
after the MPC design's threaded products the idle thread would otherwise spin for some
0.1 s of CPU into the first runs measured). The first line
is the paper's 4-agent paper-noise run over 30 s (the real-time factor).

    python studies/benchmarks/scaling.py [--sizes 4,16,64,256,1024,4096]
        [--duration 2] [--agents-max 64] [--repeat 3] [--rounds 3]
    python studies/benchmarks/scaling.py --cli 1024 [--cli-duration 30]

``--cli N`` instead writes the N-agent scenario to a TOML file and times
``hycosim run FILE --format npz --no-figures`` end to end in a child process,
with its peak memory.

Each N's first round also runs the fleet with every step in Python (compiled kernels,
``Master(native=False)``: what the native macro steps of D33 buy, ``native_speedup``) and
gives the largest difference of the compiled fleet's trace from the numpy one's
(``trace_difference_vs_numpy``, relative to each signal's magnitude).

Aims (issue 38): compiled, 0.6 us per agent-step or less for every N >= 256 and 8 us or
less at N = 4, the traces equal to numpy's to 1e-9.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]


def scenario(n: int, duration: float) -> dict:
    from hycosim.studies.scenario import load_scenario

    side = int(n ** 0.5 + 0.999)
    offsets = [[-1.5 * (i // side), 1.5 * (i % side), 0.0] for i in range(n)]
    over = {"duration": duration, "formation.agents": n, "formation.offsets": offsets,
            "disturbance.noise_start": 0.0, "disturbance.constant_start": 0.0}
    if n != 4:
        over["formation.topology"] = "ring"
        over["formation.leaders"] = list(range(0, n, 16))
    return load_scenario("paper-noise", over)


def measure(sc: dict, layout: str, kernel: str = "auto", native: bool = True,
            keep: dict | None = None) -> dict:
    """Build and run ``sc`` in ``layout`` with the blocks' ``kernel`` ('auto': compiled;
    'numpy') and the master's native steps (``native``, D33): build seconds, run seconds,
    us per agent-step and the steps made natively; ``keep`` gets the trace."""
    from hycosim.automaton import Master
    from hycosim.studies.builder import build

    os.environ["HYCOSIM_KERNEL"] = kernel  # read when the blocks are built
    t0 = time.perf_counter()
    d, info = build(sc, layout=layout)
    master = Master(d, sc.dt, record=info.record, progress=False, native=native)
    t1, c1 = time.perf_counter(), time.process_time()
    trace = master.run(sc.duration)
    t2, c2 = time.perf_counter(), time.process_time()
    del os.environ["HYCOSIM_KERNEL"]
    if keep is not None:
        keep["trace"] = trace
    n, k = sc.formation.agents, int(round(sc.duration / sc.dt))
    # CPU time beside wall time: on a shared machine the wall clock counts the time the
    # process waits for a core
    return {"build_s": round(t1 - t0, 4), "run_s": round(t2 - t1, 4),
            "us_per_agent_step": round(1e6 * (t2 - t1) / (n * k), 3),
            "cpu_us_per_agent_step": round(1e6 * (c2 - c1) / (n * k), 3),
            "native_steps": master.native_steps}


def trace_difference(a, b) -> float:
    """The largest difference of two traces' signals, relative to each signal's largest
    magnitude (1 near zero)."""
    return max(float(np.max(np.abs(a.signals[s] - b.signals[s])) /
                     max(1.0, float(np.max(np.abs(a.signals[s])))))
               for s in a.signals if a.signals[s].size)


def median_of(repeat: int, sc: dict, layout: str) -> dict:
    """:func:`measure` ``repeat`` times; the run with the median stepping time (this
    shared machine's speed varies from run to run), with every run's seconds."""
    runs = sorted((measure(sc, layout) for _ in range(repeat)),
                  key=lambda m: m["cpu_us_per_agent_step"])
    return {**runs[len(runs) // 2], "run_s_all": [m["run_s"] for m in runs]}


def child(n: int, duration: float, agents_max: int, repeat: int) -> dict:
    sc = scenario(n, duration)
    measure(scenario(n, 0.05), "fleet")  # warm-up: imports, design cache
    row = {"agents": n, "fleet": median_of(repeat, sc, "fleet"),
           "peak_rss_MB": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)}
    if agents_max:  # the first round: the baselines, in this process
        compiled, numpy_ = {}, {}
        measure(sc, "fleet", keep=compiled)
        row["fleet_numpy"] = measure(sc, "fleet", "numpy", keep=numpy_)
        row["kernel_speedup"] = round(row["fleet_numpy"]["run_s"] / row["fleet"]["run_s"], 2)
        # the compiled kernels with every step in Python: what the native steps buy
        row["fleet_python_steps"] = measure(sc, "fleet", native=False)
        row["native_speedup"] = round(row["fleet_python_steps"]["run_s"] /
                                      row["fleet"]["run_s"], 2)
        row["trace_difference_vs_numpy"] = trace_difference(numpy_["trace"],
                                                            compiled["trace"])
    if n <= agents_max:
        row["agents_layout"] = measure(sc, "agents")
        row["fleet_speedup"] = round(row["agents_layout"]["run_s"] / row["fleet"]["run_s"], 2)
    return row


def cli_run(n: int, duration: float) -> dict:
    """``hycosim run`` of the N-agent ring scenario: wall time and peak memory."""
    import tempfile

    from hycosim.studies.scenario import plain

    sc = scenario(n, duration)
    f = sc.formation
    toml = (f'name = "ring{n}"\nduration = {duration}\n[formation]\nagents = {n}\n'
            f'topology = "ring"\nleaders = {plain(f.leaders)}\noffsets = {plain(f.offsets)}\n'
            f'[disturbance]\nnoise_sigma = {plain(sc.disturbance.noise_sigma)}\n')
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"ring{n}.toml"
        path.write_text(toml)
        code = ("import resource, sys, time; from hycosim.studies.cli import main; "
                "t = time.perf_counter();"
                f" rc = main(['run', {str(path)!r}, '--format', 'npz', '--no-figures', '--out',"
                f" {str(Path(tmp) / 'out')!r}]); print('RESULT', rc, time.perf_counter() - t,"
                " resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)")
        t0 = time.perf_counter()
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                             cwd=ROOT)
        wall = time.perf_counter() - t0
        line = [ln for ln in out.stdout.splitlines() if ln.startswith("RESULT")]
        if not line:
            sys.exit(f"hycosim run failed:\n{out.stderr}")
        _, rc, inner, rss = line[0].split()
        size = (Path(tmp) / "out" / "trace.npz").stat().st_size / 2 ** 20
    return {"agents": n, "flight_s": duration, "exit_code": int(rc),
            "wall_s_process": round(wall, 2), "wall_s_command": round(float(inner), 2),
            "peak_rss_MB": round(float(rss), 1), "trace_npz_MB": round(size, 1)}


def paper_noise(repeat: int) -> dict:
    from hycosim.studies.scenario import load_scenario

    sc = load_scenario("paper-noise")
    measure(load_scenario("paper-noise", {"duration": 0.05}), "fleet")
    m = median_of(repeat, sc, "fleet")
    m["real_time_factor"] = round(sc.duration / m["run_s"], 1)
    return m


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="4,16,64,256,1024,4096")
    ap.add_argument("--duration", type=float, default=2.0)
    ap.add_argument("--agents-max", type=int, default=64)
    ap.add_argument("--repeat", type=int, default=3,
                    help="fleet runs per N in one process; the median is kept")
    ap.add_argument("--rounds", type=int, default=3,
                    help="processes per N, interleaved over the sizes; the median is reported")
    ap.add_argument("--child", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--cli", type=int, help="time `hycosim run` of an N-agent scenario")
    ap.add_argument("--cli-duration", type=float, default=30.0)
    args = ap.parse_args(argv)
    if args.cli:
        res = cli_run(args.cli, args.cli_duration)
        print(json.dumps(res, indent=1))
        return res
    if args.child:
        print(json.dumps(child(args.child, args.duration, args.agents_max, args.repeat)))
        return {}
    load, sizes = os.getloadavg()[0], [int(v) for v in args.sizes.split(",")]
    from hycosim.studies.cli import BLAS_THREAD_TIMEOUT

    env = dict(os.environ)
    env.setdefault("OPENBLAS_THREAD_TIMEOUT", BLAS_THREAD_TIMEOUT)  # (as the command's)
    runs: dict[int, list[dict]] = {n: [] for n in sizes}
    for r in range(args.rounds):  # rounds interleave the sizes: a slow spell hits them all
        for n in sizes:
            out = subprocess.run([sys.executable, __file__, "--child", str(n), "--duration",
                                  str(args.duration), "--repeat", str(args.repeat),
                                  "--agents-max", str(args.agents_max if r == 0 else 0)],
                                 capture_output=True, text=True, cwd=ROOT, env=env)
            if out.returncode:
                sys.exit(f"N = {n} failed:\n{out.stderr}")
            runs[n].append(json.loads(out.stdout.strip().splitlines()[-1]))
    rows = []
    for n in sizes:
        first, by_cost = runs[n][0], sorted(runs[n],
                                            key=lambda x: x["fleet"]["cpu_us_per_agent_step"])
        row = {**first, "fleet": {**by_cost[len(by_cost) // 2]["fleet"],
                                  "us_per_agent_step_all": [x["fleet"]["us_per_agent_step"]
                                                            for x in runs[n]],
                                  "cpu_us_per_agent_step_all": [
                                      x["fleet"]["cpu_us_per_agent_step"] for x in runs[n]]},
               "peak_rss_MB": max(x["peak_rss_MB"] for x in runs[n])}
        for key, base in (("fleet_speedup", "agents_layout"), ("kernel_speedup", "fleet_numpy"),
                          ("native_speedup", "fleet_python_steps")):
            if key in row:  # against the median fleet run
                row[key] = round(row[base]["run_s"] / row["fleet"]["run_s"], 2)
        rows.append(row)
    costs = {r["agents"]: r["fleet"]["cpu_us_per_agent_step"] for r in rows}
    big = [c for n, c in costs.items() if n >= 64]
    res = {"paper_noise_4_agents_30_s": paper_noise(args.repeat), "sizes": rows,
           "flatness_over_N_ge_64": round(max(big) / min(big), 3) if big else None,
           "max_cpu_us_per_agent_step_N_ge_256": max((c for n, c in costs.items()
                                                      if n >= 256), default=None),
           "cpu_us_per_agent_step_N_4": costs.get(4),
           "max_trace_difference_vs_numpy": max((r["trace_difference_vs_numpy"] for r in rows
                                                 if "trace_difference_vs_numpy" in r),
                                                default=None),
           "load_average": [round(load, 2), round(os.getloadavg()[0], 2)],
           "openblas_thread_timeout": env["OPENBLAS_THREAD_TIMEOUT"]}
    print(json.dumps(res, indent=1))
    return res


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    main()
