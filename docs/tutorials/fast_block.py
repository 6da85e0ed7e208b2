"""A compiled kernel for your own fleet block.

A block serving N instances spends its time in numpy's per-call cost when N is
small. This block (a first-order filter per instance with a saturation,
``x+ = x + a (clip(u) - x)``) gets a C twin of its step in three steps:

1. the block calls one kernel object; its numpy version is the reference;
2. the C twin's arguments are declared once, by name and type (``Signature``), in a
   ``Library`` (its C sources; the ctypes struct and the C struct of a generated
   header come from that list), and the C entry point reads that struct's fields;
3. the twin (a ``Twin``) has the reference's methods and owns its buffers; the
   block's module registers it (``register``, with the self-test a fresh build runs)
   and the block calls ``accelerate``, which gives the twin or, with
   ``kernel='numpy'`` or no compiler, the reference.

In a package the ``Library``, the twin and ``register(...)`` sit at module level beside
the numpy kernel, the C file beside the module; here the source is written at run time.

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
from hycosim.automaton.native import Library, Signature, Twin, accelerate, agree, register

SOURCE = r"""
#include <math.h>
#include "tutorial_filter_args.h"

int k_filter_step(const struct k_filter_step_args *arg) {
    for (int i = 0; i < arg->n; i++)
        arg->x[i] += arg->a * (fmin(fmax(arg->u[i], arg->lo), arg->hi) - arg->x[i]);
    return 0;
}
"""
STEP = Signature("k_filter_step", "int n; double a; double lo; double hi; const double *u; "
                                  "double *x")
LIBRARY: Library  # made by declare() once the source is written


class FilterKernel:  # 1. the reference: numpy; the state x is its own
    def __init__(self, n: int, k: int, lo: float, hi: float):
        self.lo, self.hi = lo, hi
        self.x = np.zeros((n, k))  # written in place: the twin holds its address

    def step(self, u: np.ndarray, a: float) -> None:
        self.x += a * (np.minimum(np.maximum(u, self.lo), self.hi) - self.x)


class FilterTwin(Twin):  # 3. the same method in C, with its own buffers
    def __init__(self, ref: FilterKernel, lib) -> None:
        super().__init__(ref, lib, LIBRARY)
        self.u = np.zeros_like(ref.x)
        self.call = self.bind("k_filter_step", n=ref.x.size, a=0.0, lo=ref.lo, hi=ref.hi,
                              u=self.u, x=ref.x)  # every field by name, checked

    def step(self, u: np.ndarray, a: float) -> None:
        np.copyto(self.u, u)
        self.call.args.a = a  # a scalar set by name
        self.call()  # the return code is checked here (below 0: KernelError)


class SaturatedFilter(Block):
    """N first-order filters with input saturation: input ``u`` (N, k), output ``y``."""

    def __init__(self, name: str, instances: int, k: int, tau: float, lo: float, hi: float,
                 *, kernel: str = "auto"):
        super().__init__(name, {"u": (instances, k)}, {"y": (instances, k)})
        self.tau = tau
        self.kernel = accelerate("tutorial_filter", kernel, FilterKernel(instances, k, lo, hi))
        self.x = self.kernel.x

    def initialize(self, t0: float) -> None:
        self.x[:] = 0.0

    def output(self, t: float) -> None:
        self.y["y"] = self.x.copy()

    def do_step(self, t: float, h: float) -> None:
        self.kernel.step(self.u["u"], 1.0 - math.exp(-h / self.tau))


class Held(Block):
    """A constant (N, k) input."""

    stateless = True

    def __init__(self, name: str, value: np.ndarray):
        super().__init__(name, outputs={"out": value.shape})
        self.y["out"] = value


def _selftest() -> None:  # 2. run on each fresh build: compiled against numpy
    rng = np.random.default_rng(1)
    agree(lambda k: SaturatedFilter("f", 4, 3, tau=0.05, lo=-1.0, hi=1.0, kernel=k),
          lambda k: {"u": rng.normal(0.0, 2.0, (4, 3))}, 5)


def declare(source: Path) -> None:
    """The library and the registration (module level in a package)."""
    global LIBRARY
    LIBRARY = Library("tutorial_filter", [source], [STEP])
    register("tutorial_filter", LIBRARY, ["k_filter_step"], "fast_block.FilterKernel",
             twin=FilterTwin, selftest=_selftest)


def run(kernel: str, n: int, steps: int) -> tuple[np.ndarray, float]:
    rng = np.random.default_rng(0)
    d = Diagram([Held("u", rng.normal(0.0, 2.0, (n, 3))),
                 SaturatedFilter("f", n, 3, tau=0.05, lo=-1.0, hi=1.0, kernel=kernel)])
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
        declare(source)
        (y_np, t_np), (y_c, t_c) = (run(k, args.instances, args.steps) for k in ("numpy", "c"))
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
