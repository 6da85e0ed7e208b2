"""A bouncing ball as a hybrid automaton in a diagram.

g = 9.81 m/s^2, restitution 0.8, dropped from 1 m at rest. One mode FALL
with a self-loop BOUNCE: guard -h (enabled when the ball goes below the
ground), reset v := -e v. With located events the impact times match the
analytic ones to round-off; with sampled guards each impact is seen at the
first communication point after the ball went below ground, and the late
bounces shift the later flights a little (about one step in all at 1 ms).
Prints, as its last line, a JSON object with the
first 10 impact times and the semantics used; ``--compare`` adds the analytic
times and the largest error.

    python studies/examples/bouncing_ball.py            # located events
    python studies/examples/bouncing_ball.py --sampled  # guards sampled at communication points
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
from hycosim.automaton import Diagram, Edge, HybridAutomaton, Master, Mode

G, E, H0 = 9.81, 0.8, 1.0


def analytic_impacts(n: int, g: float = G, e: float = E, h0: float = H0) -> list[float]:
    """Impact times of the ideal ball: t1 = sqrt(2 h0 / g), then flights of 2 e^k v1 / g."""
    t1 = math.sqrt(2.0 * h0 / g)
    v1 = g * t1
    times, t = [t1], t1
    for k in range(1, n):
        t += 2.0 * (e ** k) * v1 / g
        times.append(t)
    return times


def build(semantics: str) -> HybridAutomaton:
    fall = Mode("FALL", flow=lambda t, x, u: np.array([x[1], -G]))
    bounce = Edge("FALL", "FALL", guard=lambda t, x, u: -x[0], direction=+1,
                  reset=lambda t, x, u: np.array([x[0], -E * x[1]]), name="bounce")
    return HybridAutomaton("ball", [fall], [bounce], "FALL", x0=[H0, 0.0], semantics=semantics,
                           outputs={"x": 2})


def run(semantics: str = "located", step: float = 1e-3, n_impacts: int = 10) -> list[float]:
    """Simulate until ``n_impacts`` impacts have happened; return their times."""
    d = Diagram([build(semantics)])
    t_stop = analytic_impacts(n_impacts + 1)[-1] - 0.5 * (
        analytic_impacts(n_impacts + 1)[-1] - analytic_impacts(n_impacts)[-1])
    trace = Master(d, step).run(round(t_stop / step) * step)
    return [j.t for j in trace.jumps][:n_impacts]


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sampled", action="store_true", help="sample guards at communication points")
    ap.add_argument("--step", type=float, default=1e-3, help="master step in s (default 1e-3)")
    ap.add_argument("--compare", action="store_true", help="add analytic times and the max error")
    args = ap.parse_args(argv)
    semantics = "sampled" if args.sampled else "located"
    times = run(semantics, args.step)
    result: dict = {"impact_times": times, "mode": semantics}
    if args.compare:
        exact = analytic_impacts(len(times))
        result["analytic"] = exact
        result["max_abs_error_s"] = max(abs(a - b) for a, b in zip(times, exact, strict=True))
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
