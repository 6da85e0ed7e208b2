"""Small blocks and diagrams several engine test files share."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
from hycosim.automaton import Block, Constant, Diagram, Gain

from tests.helpers import ROOT


class Clock(Block):
    """Records the times it is called with (output and step), no outputs needed."""

    def __init__(self, name, period=None):
        super().__init__(name, outputs={"out": 1}, period=period)
        self.out_t, self.step_t, self.step_h = [], [], []

    def output(self, t):
        self.out_t.append(t)
        self.y["out"] = np.array([t])

    def do_step(self, t, h):
        self.step_t.append(t)
        self.step_h.append(h)


def chain(n=3, feedthrough=True):
    """A constant feeding ``n`` gains in a row."""
    d = Diagram([Constant("c", [2.0])] + [Gain(f"g{i}", 3.0, size=1) for i in range(n)])
    prev = "c"
    for i in range(n):
        d.connect(f"{prev}.out", f"g{i}.in")
        prev = f"g{i}"
    return d


def last_json(script: str, *args: str) -> dict:
    """The JSON line an example script prints last."""
    out = subprocess.run([sys.executable, str(ROOT / script), *args], capture_output=True,
                         text=True, check=True, cwd=ROOT).stdout
    return json.loads(out.strip().splitlines()[-1])
