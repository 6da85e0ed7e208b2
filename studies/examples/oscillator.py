"""A mass-spring-damper shaken by a random force: your own model under ``hycosim run`` and
``hycosim sweep`` (docs/own_model.md).

    m x'' + c x' + k x = F(t),   x(0) = x0, x'(0) = 0,

F a Gaussian sample of standard deviation ``sigma`` N per step, from the run's seed.
``hycosim run studies/examples/oscillator.py --set k=9`` runs it;
``hycosim sweep oscillator`` sweeps ``k`` and ``c`` over five seeds. It declares
``BATCH = True``: built with ``seeds=[...]``, it is that many independent copies (one
column each), so a sweep runs several seeds of a case as one diagram.
"""

from __future__ import annotations

import numpy as np
from hycosim.automaton import Block, Diagram, ODEBlock, Trace

#: The parameters and their defaults (``--set NAME=VALUE``, a sweep's keys).
PARAMETERS = {"m": 1.0, "k": 4.0, "c": 0.4, "sigma": 0.5, "x0": 1.0}
DT = 0.01        #: the step, s (``--set dt=...`` overrides it)
DURATION = 10.0  #: the run, s (``--duration``)
BATCH = True     #: build(params, seeds=[...]) gives one copy per seed
RECORD = {"x": "plant.y", "force": "force.out"}


class Shaker(Block):
    """One Gaussian force per copy and step, each copy from its own seed's generator."""

    def __init__(self, name: str, seeds: list[int], sigma: float):
        super().__init__(name, outputs={"out": len(seeds)})
        self.seeds, self.sigma = list(seeds), float(sigma)

    def initialize(self, t0: float) -> None:
        self.rngs = [np.random.default_rng(s) for s in self.seeds]
        self._draw()

    def _draw(self) -> None:
        self.y["out"] = self.sigma * np.array([r.standard_normal() for r in self.rngs])

    def do_step(self, t: float, h: float) -> None:
        self._draw()


def build(params: dict, seeds: list[int]) -> Diagram:
    """The oscillator for each seed of ``seeds``: state (x, v) per copy, output x."""
    m, k, c = params["m"], params["k"], params["c"]
    n = len(seeds)

    def f(t, s, u):
        x, v = s[:n], s[n:]
        return np.concatenate([v, (u["F"] - c * v - k * x) / m])

    x0 = np.concatenate([np.full(n, params["x0"]), np.zeros(n)])
    plant = ODEBlock("plant", f, x0, inputs={"F": n}, output=lambda t, s, u: s[:n], n_out=n)
    d = Diagram([Shaker("force", seeds, params["sigma"]), plant])
    d.connect("force.out", "plant.F")
    return d


def metrics(trace: Trace, params: dict) -> dict:
    """RMS and final displacement, and the energy at the end (J)."""
    x = np.asarray(trace["x"], dtype=float)
    v = np.gradient(x, trace.t) if len(trace.t) > 1 else np.zeros_like(x)
    return {"rms_x_m": float(np.sqrt(np.mean(x ** 2))), "final_x_m": float(x[-1]),
            "final_energy_J": float(0.5 * params["m"] * v[-1] ** 2
                                    + 0.5 * params["k"] * x[-1] ** 2)}
