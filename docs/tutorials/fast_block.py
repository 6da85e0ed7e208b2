"""A compiled kernel for your own fleet block.

A block serving N instances spends its time in numpy's per-call cost when N is
small: a handful of array operations on arrays of a few elements. This
tutorial gives such a block (a first-order filter per instance, with a
saturation, ``x+ = x + a (clip(u) - x)``) a C twin of its step, the way the
project's own fleet blocks have theirs:

1. the numpy path stays, as the reference and the fallback;
2. the C source is compiled on first use and cached (``compile_library``);
3. the block owns its buffers and packs the addresses once into a ``Call``
   (one foreign call per step, one argument);
4. both paths are run on the same inputs and must agree (here exactly: the
   same operations in the same order).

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

from automaton import Block, Diagram, Master
from automaton.native import Buffers, Call, choose, compile_library, typed

SOURCE = r"""
#include <math.h>
#include <stdint.h>

/* x <- x + a * (min(max(u, lo), hi) - x) for N x k values. */
static void filter_step(int n, const double *u, double *x, const double *p) {
    const double a = p[0], lo = p[1], hi = p[2];
    for (int i = 0; i < n; i++) x[i] += a * (fmin(fmax(u[i], lo), hi) - x[i]);
}

/* The entry point: its parameters as int64 words (ints and addresses). */
int k_filter_step(const int64_t *w) {
    filter_step((int)w[0], (const double *)(intptr_t)w[1], (double *)(intptr_t)w[2],
                (const double *)(intptr_t)w[3]);
    return 0;
}
"""


class SaturatedFilter(Block):
    """N first-order filters with input saturation: input ``u`` (N, k), output ``y``."""

    def __init__(self, name: str, instances: int, k: int, tau: float, lo: float, hi: float,
                 *, source: Path, kernel: str = "auto"):
        super().__init__(name, {"u": (instances, k)}, {"y": (instances, k)})
        self.tau, self.lo, self.hi = tau, lo, hi
        self.x = np.zeros((instances, k))  # updated in place: the kernel keeps its address

        def load():
            lib = compile_library("tutorial-filter", [source])
            return lib and typed(lib, ["k_filter_step"])

        self._lib = choose(kernel, load)
        if self._lib is not None:
            self._b = Buffers(u=(instances, k), p=np.zeros(3))
            self._step = Call(self._lib.k_filter_step, self.x.size, self._b.u, self.x,
                              self._b.p)

    def initialize(self, t0: float) -> None:
        self.x[:] = 0.0

    def output(self, t: float) -> None:
        self.y["y"] = self.x.copy()

    def do_step(self, t: float, h: float) -> None:
        a = 1.0 - math.exp(-h / self.tau)
        if self._lib is None:  # the reference
            self.x += a * (np.minimum(np.maximum(self.u["u"], self.lo), self.hi) - self.x)
            return
        np.copyto(self._b.u, self.u["u"])
        self._b.p[:] = (a, self.lo, self.hi)
        self._step()

    def get_state(self):
        return self.x.copy()

    def set_state(self, state) -> None:
        self.x[:] = state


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
