"""Start-up cost of the scenario schema: ``import hycosim.studies.scenario``, ``load_scenario``
of a built-in scenario and of N-agent ring scenario files (the TOML parser's share
apart), and ``dump_scenario``.

With ``--against ROOT`` (the root of another hycosim tree, e.g. an extracted
``git archive`` of an older commit) both trees are measured in interleaved rounds:
the loads in ONE process (the other tree's ``studies/scenario.py`` imported under
another name), the import in child processes (``-X importtime``: the module's own
and cumulative microseconds), medians and the ratios this / other.

    python studies/benchmarks/scenario_load.py [--against ROOT] [--sizes 4096,16384]
        [--rounds 9]
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def ring_file(folder: Path, n: int) -> Path:
    """The N-agent ring scenario of ``end_to_end.py`` (slots 1.5 m apart) as a file."""
    side = int(n ** 0.5 + 0.999)
    offsets = [[-1.5 * (i // side), 1.5 * (i % side), 0.0] for i in range(n)]
    path = folder / f"ring{n}.toml"
    path.write_text(f'name = "ring{n}"\nduration = 1.0\n[formation]\nagents = {n}\n'
                    f'topology = "ring"\nleaders = {list(range(0, n, 16))}\n'
                    f'offsets = {offsets}\n')
    return path


def _module(root: Path, name: str):
    if root == ROOT:
        import hycosim.studies.scenario as mod

        return mod
    spec = importlib.util.spec_from_file_location(name, root / "studies" / "scenario.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _import_us(root: Path) -> tuple[int, int]:
    """(own, cumulative) microseconds of ``import hycosim.studies.scenario`` in a fresh process."""
    r = subprocess.run([sys.executable, "-X", "importtime", "-c",
                        "import hycosim.studies.scenario"],
                       cwd=root, env={**os.environ, "PYTHONPATH": str(root)},
                       capture_output=True, text=True, check=True)
    m = re.search(r"(\d+) \|\s+(\d+) \| studies\.scenario$", r.stderr, re.M)
    return int(m.group(1)), int(m.group(2))


def _time(f) -> float:
    t0 = time.perf_counter()
    f()
    return time.perf_counter() - t0


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--against", type=Path, help="another hycosim tree's root")
    ap.add_argument("--sizes", default="4096,16384")
    ap.add_argument("--rounds", type=int, default=9)
    args = ap.parse_args(argv)
    import tomllib

    trees = {"this": ROOT} | ({"other": args.against.resolve()} if args.against else {})
    mods = {k: _module(root, f"scenario_{k}") for k, root in trees.items()}
    for mod in mods.values():  # built-in names from this tree in both
        mod.SCENARIO_DIR = mods["this"].SCENARIO_DIR
    out: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        cases = {"paper-noise": ("paper-noise", 20 * args.rounds)}
        for n in map(int, args.sizes.split(",")):
            cases[f"ring{n}"] = (ring_file(Path(tmp), n), args.rounds)
        for name, (ref, rounds) in cases.items():
            t: dict[str, list[float]] = {k: [] for k in [*mods, "tomllib"]}
            for _ in range(rounds):
                for k, mod in mods.items():
                    t[k].append(_time(lambda mod=mod, ref=ref: mod.load_scenario(ref)))
                if name != "paper-noise":
                    t["tomllib"].append(_time(lambda ref=ref: tomllib.loads(Path(ref).read_text())))
            out[f"load {name} ms"] = {k: round(statistics.median(v) * 1e3, 3)
                                      for k, v in t.items() if v}
            if name != "paper-noise":
                loaded = {k: mod.load_scenario(ref) for k, mod in mods.items()}
                d = {k: [_time(lambda k=k, loaded=loaded: mods[k].dump_scenario(loaded[k]))
                         for _ in range(rounds)] for k in mods}
                out[f"dump {name} ms"] = {k: round(statistics.median(v) * 1e3, 3)
                                          for k, v in d.items()}
    imp: dict[str, list[tuple[int, int]]] = {k: [] for k in trees}
    for _ in range(2 * args.rounds + 1):
        for k, root in trees.items():
            imp[k].append(_import_us(root))
    out["import hycosim.studies.scenario ms (own, cumulative)"] = {
        k: (round(statistics.median(o for o, _ in v) / 1e3, 2),
            round(statistics.median(c for _, c in v) / 1e3, 1)) for k, v in imp.items()}
    if args.against:
        out["ratios this/other"] = {
            key: (round(v["this"] / v["other"], 2) if not isinstance(v["this"], tuple) else
                  tuple(round(a / b, 2) for a, b in zip(v["this"], v["other"], strict=True)))
            for key, v in out.items()}
    print(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
