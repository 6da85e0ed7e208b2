"""A compiled kernel for your own fleet block.

A block serving N instances spends its time in numpy's per-call cost when N is
small. This block (a first-order filter per instance with a saturation,
``x+ = x + a (clip(u) - x)``) gets a C twin of its step in three steps:

1. the block calls one kernel object; its numpy version is the reference;
2. the C twin's arguments are declared once, by name and type (``Signature``):
   the ctypes struct and the C struct (a generated header) come from that list;
3. the twin has the reference's methods and owns its buffers; ``choose``
   picks it (or the reference, with ``kernel='numpy'`` or no compiler).

    python docs/tutorials/fast_block.py [--out DIR] [--instances 8]
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
import time
from pathlib import Path

import numpy as np
from hycosim.automaton import Block, Diagram, Master
from hycosim.automaton.native import Signature, choose, compile_library, header

SOURCE = r"""
#include <math.h>
#include "filter_args.h"

int k_filter_step(const struct k_filter_step_args *a) {
    for (int i = 0; i < a->n; i++)
        a->x[i] += a->a * (fmin(fmax(a->u[i], a->lo), a->hi) - a->x[i]);
    return 0;
}
"""
STEP = Signature("k_filter_step", "int n; double a; double lo; double hi; const double *u; "
                                  "double *x")


class FilterKernel:  # 1. the reference: numpy
    def __init__(self, lo: float, hi: float):
        self.lo, self.hi = lo, hi

    def step(self, x: np.ndarray, u: np.ndarray, a: float) -> None:
        x += a * (np.minimum(np.maximum(u, self.lo), self.hi) - x)


class FilterTwin(FilterKernel):  # 3. the same method in C, with its own buffers
    def __init__(self, lo: float, hi: float, lib, x: np.ndarray):
        super().__init__(lo, hi)
        self.u = np.zeros_like(x)
        self.call = STEP.bind(lib, n=x.size, a=0.0, lo=lo, hi=hi, u=self.u, x=x)  # checked

    def step(self, x: np.ndarray, u: np.ndarray, a: float) -> None:
        np.copyto(self.u, u)
        self.call.args.a = a  # a scalar set by name
        self.call()


class SaturatedFilter(Block):
    """N first-order filters with input saturation: input ``u`` (N, k), output ``y``."""

    def __init__(self, name: str, instances: int, k: int, tau: float, lo: float, hi: float,
                 *, source: Path, kernel: str = "auto"):
        super().__init__(name, {"u": (instances, k)}, {"y": (instances, k)})
        self.tau = tau
        self.x = np.zeros((instances, k))  # written in place: the twin holds its address
        lib = choose(kernel, lambda: compile_library(  # 2. the header from the Signature
            "tutorial-filter", [source], generated={"filter_args.h": header([STEP], "FILTER")}))
        self.kernel = FilterKernel(lo, hi) if lib is None else FilterTwin(lo, hi, lib, self.x)

    def initialize(self, t0: float) -> None:
        self.x[:] = 0.0

    def output(self, t: float) -> None:
        self.y["y"] = self.x.copy()

    def do_step(self, t: float, h: float) -> None:
        self.kernel.step(self.x, self.u["u"], 1.0 - math.exp(-h / self.tau))


class Held(Block):
    """A constant (N, k) input."""

    stateless = True

    def __init__(self, name: str, value: np.ndarray):
        super().__init__(name, outputs={"out": value.shape})
        self.y["out"] = value


def run(kernel: str, source: Path, n: int, steps: int) -> tuple[np.ndarray, float]:
    rng = np.random.default_rng(0)
    d = Diagram([Held("u", rng.normal(0.0, 2.0, (n, 3))),
                 SaturatedFilter("f", n, 3, tau=0.05, lo=-1.0, hi=1.0, source=source,
                                 kernel=kernel)])
    d.connect("u.out", "f.u")
    t0 = time.perf_counter()
    tr = Master(d, 0.01).run(steps * 0.01)
    return tr["f.y"], time.perf_counter() - t0


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path)
    ap.add_argument("--instances", type=int, default=8)
    ap.add_argument("--steps", type=int, default=2000)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp)
        out.mkdir(parents=True, exist_ok=True)
        source = out / "filter.c"
        source.write_text(SOURCE)
        (y_np, t_np), (y_c, t_c) = (run(k, source, args.instances, args.steps)
                                    for k in ("numpy", "c"))
        y_exact = np.clip(np.random.default_rng(0).normal(0.0, 2.0, (args.instances, 3)),
                          -1.0, 1.0)  # where the filters settle
        res = {"instances": args.instances, "steps": args.steps,
               "max_abs_difference_c_vs_numpy": float(np.abs(y_c - y_np).max()),
               "settled_error": float(np.abs(y_c[-1] - y_exact).max()),
               "numpy_s": round(t_np, 4), "c_s": round(t_c, 4),
               "numpy_over_c": round(t_np / t_c, 2)}
    print(json.dumps(res, indent=1))
    return res


if __name__ == "__main__":
    main()
