"""End-to-end time of one ``hycosim run`` command, start-up included.

Runs ``python -m studies.cli run paper-noise --controller hybrid --no-figures``
(or the command given by ``--args``) ``--repeats`` times, each in a fresh
subprocess writing a fresh ``--out`` folder, and prints JSON with, per
bytecode mode:

- ``command_s``: median wall time of the whole process (interpreter start-up,
  imports, argument parsing, scenario loading, diagram build, stepping,
  summary, writing the outputs);
- ``stepping_s``: median of the run's own ``summary.json`` ``wall_time_s``
  (the master's stepping only), and ``rest_s``, the median of the difference
  (everything but the stepping);
- the floors, timed the same way in the same process, each run interleaved
  with the command's: ``python -c pass`` (``python_s``) and
  ``python -c "import numpy"`` (``numpy_s``), and the ratios
  ``command_over_numpy`` and ``rest_over_numpy`` (1.0 would be a command that
  costs no more than importing numpy);
- ``real_time_factor``: simulated seconds over the median ``stepping_s``.

Bytecode modes (``--modes``):

- ``warm``: what a user has. ``PYTHONDONTWRITEBYTECODE`` is unset and one
  untimed warm-up run writes the ``.pyc`` files first.
- ``compile``: every project module is compiled on every run (as in a shell
  with ``PYTHONDONTWRITEBYTECODE=1`` and no ``__pycache__``): the packages are
  copied without their ``__pycache__`` into a temporary folder that the
  command runs from, with ``PYTHONDONTWRITEBYTECODE=1``; the libraries
  (numpy, scipy, ...) keep their installed bytecode.

The issue's aim (issue 11) is ``command_s`` under 1.0 s with ``stepping_s``
at most 0.30 s (100 times real time for the 30 s flight) on the 2-core
machine. The load average at the start and the end is in the output: a busy
machine inflates every number.

    python studies/benchmarks/cli_time.py [--repeats 5] [--modes warm,compile]
        [--args "run paper-noise --controller hybrid --no-figures"]
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("automaton", "components", "studies", "fmus")
COMMAND = "run paper-noise --controller hybrid --no-figures"


def _timed(argv: list[str], cwd: Path, env: dict) -> float:
    """Wall time (s) of one child process; its failure ends the benchmark."""
    t0 = time.perf_counter()
    out = subprocess.run(argv, cwd=cwd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if out.returncode not in (0, 3):  # 3: an agent lost control, still a complete run
        sys.exit(f"{shlex.join(argv)} failed ({out.returncode}):\n{out.stderr}")
    return wall


def _source_copy(tmp: Path) -> Path:
    """The project's packages copied into ``tmp`` without bytecode (nor FMU builds)."""
    for pkg in PACKAGES:
        shutil.copytree(ROOT / pkg, tmp / pkg,
                        ignore=shutil.ignore_patterns("__pycache__", "build"))
    return tmp


def measure(mode: str, args: list[str], repeats: int) -> dict:
    """Median times of the command and of the floors in one bytecode ``mode``."""
    env = dict(os.environ)
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        if mode == "warm":
            env.pop("PYTHONDONTWRITEBYTECODE", None)
            cwd = ROOT
        elif mode == "compile":
            env["PYTHONDONTWRITEBYTECODE"] = "1"
            cwd = _source_copy(tmp / "src")
        else:
            sys.exit(f"--modes: unknown mode {mode!r}; use warm, compile")
        env.pop("PYTHONPATH", None)
        py = [sys.executable]
        cmd = py + ["-m", "hycosim.studies.cli", *args, "--force"]
        out = tmp / "out"
        if mode == "warm":
            _timed(cmd + ["--out", str(out)], cwd, env)
        walls, steps, floor_py, floor_np = [], [], [], []
        for _ in range(repeats):  # interleaved, so a change of load touches all alike
            walls.append(_timed(cmd + ["--out", str(out)], cwd, env))
            summary = json.loads((out / "summary.json").read_text())
            steps.append(summary["wall_time_s"])
            floor_py.append(_timed(py + ["-c", "pass"], cwd, env))
            floor_np.append(_timed(py + ["-c", "import numpy"], cwd, env))
    med = statistics.median
    command, numpy = med(walls), med(floor_np)
    rest = med(w - s for w, s in zip(walls, steps, strict=True))
    return {"command_s": round(command, 3), "stepping_s": round(med(steps), 3),
            "rest_s": round(rest, 3), "python_s": round(med(floor_py), 3),
            "numpy_s": round(numpy, 3), "command_over_numpy": round(command / numpy, 2),
            "rest_over_numpy": round(rest / numpy, 2),
            "real_time_factor": round(summary["duration_s"] / med(steps), 1),
            "command_runs_s": [round(w, 3) for w in walls]}


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--modes", default="warm,compile")
    ap.add_argument("--args", default=COMMAND, help=f"the hycosim arguments (default {COMMAND!r})"
                    "; --out and --force are added")
    args = ap.parse_args(argv)
    if args.repeats < 1:
        ap.error(f"--repeats must be a positive int; got {args.repeats}")
    res = {"command": f"hycosim {args.args}", "repeats": args.repeats,
           "load_average_start": os.getloadavg()[0]}
    for mode in args.modes.split(","):
        res[mode.strip()] = measure(mode.strip(), shlex.split(args.args), args.repeats)
    res["load_average_end"] = os.getloadavg()[0]
    print(json.dumps(res, indent=1))
    return res


if __name__ == "__main__":
    main()
