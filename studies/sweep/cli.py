"""``hycosim sweep``: the sub-command's options and what it prints."""

from __future__ import annotations

import sys
from pathlib import Path

from hycosim.automaton.exceptions import ParameterError

from ..cli import positive_int
from .execute import run_sweep
from .spec import MAX_RUNS, STATUSES, builtin_sweeps, load_spec


def register(sub) -> None:
    doc = sys.modules[__package__].__doc__ or ""
    p = sub.add_parser("sweep", help="run a sweep or Monte Carlo of a scenario or a model",
                       description=doc.splitlines()[0].replace("``", ""))
    p.add_argument("spec", help=f"built-in sweep ({', '.join(builtin_sweeps())}) or a spec "
                   f"file (.toml): base (a scenario or your model: .py, .fmu, .ssp, "
                   f".ssd), seeds, [set], [vary], cases, metrics")
    p.add_argument("--out", help="output directory (default: sweeps/SPEC-NAME)")
    p.add_argument("--workers", type=int, help="worker processes (default: CPU count; "
                   "with --dask local: 2)")
    p.add_argument("--dask", metavar="ADDRESS|local", help="run on a Dask scheduler at "
                   "ADDRESS, or on a LocalCluster started here ('local')")
    p.add_argument("--resume", action="store_true", help="skip the runs already in --out")
    p.add_argument("--keep-traces", action="store_true", help="save every run's trace.npz "
                   "and summary.json under --out/traces/")
    p.add_argument("--batch", type=_batch, default="auto", metavar="N|auto",
                   help="run up to N seeds of a case at once, as one fleet of independent "
                        "copies (each equal to its own run to 1e-9); default auto: about "
                        "four batches per worker, at most 50 seeds")
    p.add_argument("--timeout", type=float, metavar="SECONDS",
                   help="wall-clock limit of one run: past it the run fails and its worker "
                        "is killed (default: the spec's `timeout`, else none)")
    p.add_argument("--retry-failed", action="store_true",
                   help="with --resume: run again the runs stored as failed")
    p.add_argument("--force", action="store_true",
                   help="replace the results in --out (a run's, a study's or a sweep's)")
    p.add_argument("--no-figures", action="store_true")
    p.add_argument("--max-runs", type=positive_int(), default=MAX_RUNS, metavar="N",
                   help=f"refuse a sweep of more than N runs, cases x seeds (default "
                        f"{MAX_RUNS}); the refusal gives the estimate")
    p.set_defaults(func=_cli)


_batch = positive_int("auto")  # --batch: an int >= 1 or auto (studies.cli)


def _cli(args) -> int:
    if args.workers is not None and args.workers < 1:
        raise ParameterError(f"`--workers` must be an int >= 1; got {args.workers}.")
    spec = load_spec(args.spec, args.max_runs)
    out = Path(args.out or Path("sweeps") / spec["name"])
    if args.dask and (args.timeout or spec["timeout"]):
        print("hycosim sweep: warning: the per-run time limit is enforced by the local pool "
              "only; under --dask set the workers' own limits.", file=sys.stderr)
    res = run_sweep(args.spec, out, workers=args.workers, dask=args.dask, resume=args.resume,
                    keep_traces=args.keep_traces, figures=not args.no_figures,
                    batch=args.batch, timeout=args.timeout, retry_failed=args.retry_failed,
                    force=args.force, max_runs=args.max_runs)
    st = {s: sum(r["status"] == s for r in res.rows) for s in STATUSES}
    viol = sum(a["constraint_violations"] for a in res.aggregates)
    print(f"{spec['name']}: {res.done}/{res.total} runs ({st['ok']} ok, {st['lost-control']} "
          f"lost control, {st['failed']} failed), {viol} constraint violations, "
          f"{res.wall_time_s:.1f} s on {res.executor} (CPU time of the runs "
          f"{res.cpu_time_s:.1f} s)\nwritten to {out}")
    if res.lost:  # not a failure: runs never finished, which --resume runs
        print(f"hycosim sweep: interrupted: {res.lost}: {res.total - res.done} runs left; run "
              f"it again with --resume", file=sys.stderr)
        return 1
    if res.interrupted:
        print(f"hycosim sweep: interrupted by {res.signal}: {res.total - res.done} runs left; "
              f"run it again with --resume", file=sys.stderr)
        return 143 if res.signal == "SIGTERM" else 130
    if st["failed"]:
        first = next(r for r in res.rows if r["status"] == "failed")
        print(f"hycosim sweep: {st['failed']} of {res.total} runs failed (first: case "
              f"{first['case']} seed {first['seed']}: {first.get('error') or '?'}); "
              f"--resume --retry-failed runs them again", file=sys.stderr)
        return 1
    return 0
