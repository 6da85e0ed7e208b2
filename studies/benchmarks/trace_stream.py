"""Streamed traces against traces in memory: time and peak memory of a long fleet run.

Two parts, each alternating the two recordings round by round:

- **the command** (``hycosim run RING.toml --format npz --no-figures``, the ring
  scenarios of ``scaling.py``, in a child process each, so that each has its own peak):
  wall time and CPU time (user + system) of the child, its peak resident memory
  (``ru_maxrss`` from ``wait4``, as ``/usr/bin/time -v`` reports it) and, from its
  summary, the stepping's own wall time (``wall_time_s``: ``Master.run``) and the
  command's ratio to it; ``--stream never`` (the trace in memory) against the default
  (``auto``: streamed above 64 MiB);
- **in one process** (``--in-process``): the run, its summary and the saved ``.npz``,
  in memory and streamed, back to back in this process; CPU seconds of each phase and the
  ratio streamed / in memory, and each variant's own peak memory (Linux: the peak is
  reset before each variant through ``/proc/self/clear_refs``).

With ``--baseline DIR`` (another checkout with its own ``.venv``, say the commit before a
change) the streamed command is run a third time each round with that checkout's
interpreter, in its folder (``auto (baseline)``), alternating with this one's.
With ``--bytecode-cache`` the commands run as on a machine that keeps Python's bytecode
cache: ``PYTHONDONTWRITEBYTECODE`` (which some machines set, so that every command
compiles hycosim's modules anew, about 0.2 s) is removed from the children's environment,
and one command per checkout runs first to write the cache (into a temporary folder,
``PYTHONPYCACHEPREFIX``, removed at the end: the checkouts are left as they were).

    python studies/benchmarks/trace_stream.py [--case 1024:30 --case 4096:2] [--rounds 3]
        [--baseline DIR] [--bytecode-cache]
    python studies/benchmarks/trace_stream.py --in-process [--case 1024:30] [--rounds 3]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _toml(n: int, duration: float) -> str:
    from hycosim.studies.scenario import plain

    sys.path.insert(0, str(ROOT))
    from studies.benchmarks.scaling import scenario

    sc = scenario(n, duration)
    f = sc.formation
    return (f'name = "ring{n}"\nduration = {duration}\n[formation]\nagents = {n}\n'
            f'topology = "ring"\nleaders = {plain(f.leaders)}\noffsets = {plain(f.offsets)}\n'
            f'[disturbance]\nnoise_sigma = {plain(sc.disturbance.noise_sigma)}\n')


BASELINE = "auto (baseline)"


def cases_report(cases: list[tuple[int, float]], rounds: int,
                 baseline: Path | None = None, bytecode_cache: bool = False) -> dict:
    out: dict = {}
    variants = ["never", "auto"] + ([BASELINE] if baseline is not None else [])
    env = None
    with tempfile.TemporaryDirectory() as tmp:
        if bytecode_cache:  # (in this folder, not the checkouts': later runs stay as they were)
            env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
            env["PYTHONPYCACHEPREFIX"] = str(Path(tmp) / "pycache")
        for n, dur in cases:
            toml = Path(tmp) / f"ring{n}.toml"
            toml.write_text(_toml(n, dur))
            if env is not None and not out:  # each checkout's cache written once
                for root in [None] + ([baseline] if baseline is not None else []):
                    _measure(toml, Path(tmp) / "warm-up", "auto", root, env)
            rows: dict[str, list[dict]] = {v: [] for v in variants}
            for r in range(rounds):
                for v in (variants if r % 2 == 0 else variants[::-1]):
                    rows[v].append(_measure(toml, Path(tmp) / f"out-{variants.index(v)}",
                                            "auto" if v == BASELINE else v,
                                            baseline if v == BASELINE else None, env))
            out[f"{n}x{dur:g}s"] = {m: _median(v) for m, v in rows.items()}
    return out


def _measure(toml: Path, out: Path, mode: str, root: Path | None = None,
             env: dict | None = None) -> dict:
    """One command with its own CPU and peak memory (``wait4`` of that child alone);
    ``root``: with that checkout's ``.venv`` interpreter, in its folder; ``env``: the
    child's environment (None: this process's)."""
    code = ("import sys, time; from hycosim.studies.cli import main; "
            "t = time.perf_counter(); rc = main(sys.argv[1:]); "
            "print('WALL', time.perf_counter() - t, rc)")
    python = sys.executable if root is None else str(root / ".venv" / "bin" / "python")
    args = [python, "-c", code, "run", str(toml), "--format", "npz", "--no-figures",
            "--out", str(out), "--force", "--stream", mode]
    t0 = time.perf_counter()
    p = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         cwd=ROOT if root is None else root, env=env)
    out_b, err_b = b"", b""
    while True:  # read the pipes, then reap the child with its own usage
        o, e = p.stdout.read(), p.stderr.read()  # type: ignore[union-attr]
        out_b, err_b = out_b + o, err_b + e
        if not o and not e:
            break
    _, status, ru = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t0
    p.returncode = os.waitstatus_to_exitcode(status)
    if p.returncode:
        sys.exit(f"hycosim run failed:\n{err_b.decode()}")
    line = [ln for ln in out_b.decode().splitlines() if ln.startswith("WALL")][0].split()
    summary = json.loads((out / "summary.json").read_text())
    cmd = float(line[1])
    return {"wall_s_process": round(wall, 2), "wall_s_command": round(cmd, 2),
            "cpu_s": round(ru.ru_utime + ru.ru_stime, 2), "user_s": round(ru.ru_utime, 2),
            "sys_s": round(ru.ru_stime, 2), "peak_rss_MB": round(ru.ru_maxrss / 1024, 1),
            "stepping_s": round(summary["wall_time_s"], 2),
            "command_over_stepping": round(cmd / summary["wall_time_s"], 2),
            "streamed": summary["recording"]["streamed"],
            "trace_MB": round((out / "trace.npz").stat().st_size / 2**20, 1)}


def _median(rows: list[dict]) -> dict:
    """The round with the median command wall time, with every round's wall and peak."""
    by = sorted(rows, key=lambda r: r["wall_s_command"])
    return {**by[len(by) // 2], "wall_s_command_all": [r["wall_s_command"] for r in rows],
            "cpu_s_all": [r["cpu_s"] for r in rows],
            "peak_rss_MB_all": [r["peak_rss_MB"] for r in rows]}


def _peak_reset() -> bool:
    try:
        Path("/proc/self/clear_refs").write_text("5")
        return True
    except OSError:
        return False


def _peak_MB() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def in_process(n: int, dur: float, rounds: int) -> dict:
    """Run, summary and save of the N-agent ring, in memory and streamed, alternating."""
    import numpy as np
    from hycosim.automaton import Master
    from hycosim.studies.builder import build
    from hycosim.studies.simulation import _results

    sys.path.insert(0, str(ROOT))
    from studies.benchmarks.scaling import scenario

    sc = scenario(n, dur)
    cpu = time.process_time
    res: dict[str, list[dict]] = {"memory": [], "streamed": []}
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "trace.npz"
        for r in range(rounds):
            for kind in (("memory", "streamed") if r % 2 == 0 else ("streamed", "memory")):
                d, info = build(sc, layout="fleet")
                kw = {"stream_to": path} if kind == "streamed" else {}
                m = Master(d, sc.dt, record=info.record, progress=False, **kw)
                reset = _peak_reset()
                base = _peak_MB()
                c0 = cpu()
                tr = m.run(sc.duration)
                c1 = cpu()
                ((tr, summary),) = _results(sc, tr, info, "fleet", None, 0.0, None)
                c2 = cpu()
                tr.save_npz(path)
                c3 = cpu()
                peak = _peak_MB() - base if reset else float("nan")
                res[kind].append({"run_s": c1 - c0, "summary_s": c2 - c1, "save_s": c3 - c2,
                                  "total_s": c3 - c0, "peak_above_start_MB": peak})
                del tr, summary, m, d, info
    med = {k: {f: round(float(np.median([x[f] for x in v])), 3) for f in v[0]}
           for k, v in res.items()}
    ratios = [s["total_s"] / m_["total_s"] for s, m_ in zip(res["streamed"], res["memory"],
                                                               strict=True)]
    return {"agents": n, "flight_s": dur, "rounds": rounds, "cpu_s_median": med,
            "streamed_over_memory_total_cpu": round(float(np.median(ratios)), 3),
            "ratios": [round(x, 3) for x in ratios]}


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", action="append", default=None, metavar="N:SECONDS")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--in-process", action="store_true")
    ap.add_argument("--baseline", type=Path, default=None, metavar="DIR",
                    help="a checkout with its .venv: its streamed command alternates too")
    ap.add_argument("--bytecode-cache", action="store_true",
                    help="the commands with Python's bytecode cache (without "
                         "PYTHONDONTWRITEBYTECODE), written by a first command")
    args = ap.parse_args(argv)
    if args.baseline is not None and not (args.baseline / ".venv" / "bin" / "python").exists():
        ap.error(f"`--baseline` must be a checkout with a .venv; got {str(args.baseline)!r}.")
    cases = [(int(c.split(":")[0]), float(c.split(":")[1]))
             for c in (args.case or (["1024:30"] if args.in_process else
                                     ["1024:30", "4096:2"]))]
    load = os.getloadavg()[0]
    if args.in_process:
        report: dict = {"in_process": [in_process(n, d, args.rounds) for n, d in cases]}
    else:
        report = {"commands": cases_report(cases, args.rounds, args.baseline,
                                           args.bytecode_cache)}
        report["bytecode_cache"] = args.bytecode_cache or \
            not os.environ.get("PYTHONDONTWRITEBYTECODE")
    report["load_average"] = [round(load, 2), round(os.getloadavg()[0], 2)]
    report["cores"] = os.cpu_count()
    print(json.dumps(report, indent=1))
    return report


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    main()
