"""A thermostat with a hysteresis band, as a hybrid automaton.

dT/dt = -a (T - T_amb) + q [heater on], a = 0.1 1/s, T_amb = 15 degC,
q = 2 degC/s, set point 20 degC, band +-1 degC, start at 15 degC with the
heater ON. Edges ON->OFF (guard T - T_set, direction +1) and OFF->ON
(direction -1), both with hysteresis 1, so the heater switches off at 21 and
on at 19. Prints, as its last line, a JSON object with the located switching
times, the analytic ones and the largest error.

With ``--no-band`` the two edges act on one threshold: at T = 20 each mode
drives the state straight back into the other's guard, a Zeno (chattering)
execution; the example shows the ZenoError the engine raises instead of
hanging, and prints its message as JSON.

With ``--separate`` the room is its own block (an ODE block, as a plant FMU
would be) and the thermostat a controller automaton whose guards read the
measured temperature; the master's event location rolls both back and redoes
the step to each crossing. ``--separate --no-locate`` shows the same diagram
with guards seen only at communication points.
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
from hycosim.automaton import Diagram, Edge, HybridAutomaton, Master, Mode, ODEBlock, ZenoError

A, T_AMB, Q, T_SET = 0.1, 15.0, 2.0, 20.0


def analytic_switches(t_stop: float, band: float, t0_temp: float = T_AMB) -> list[float]:
    """Exact switching times of the first-order thermostat up to ``t_stop``."""
    times: list[float] = []
    t, temp, on = 0.0, t0_temp, True
    while True:
        t_inf = T_AMB + (Q / A if on else 0.0)
        target = T_SET + band if on else T_SET - band
        t += math.log((temp - t_inf) / (target - t_inf)) / A
        if t > t_stop:
            return times
        times.append(t)
        temp, on = target, not on


def build(band: float) -> HybridAutomaton:
    guard = lambda t, x, u: x[0] - T_SET  # noqa: E731
    modes = [Mode("ON", flow=lambda t, x, u: np.array([-A * (x[0] - T_AMB) + Q])),
             Mode("OFF", flow=lambda t, x, u: np.array([-A * (x[0] - T_AMB)]))]
    edges = [Edge("ON", "OFF", guard, direction=+1, hysteresis=band, name="switch_off"),
             Edge("OFF", "ON", guard, direction=-1, hysteresis=band, name="switch_on")]
    return HybridAutomaton("thermostat", modes, edges, "ON", x0=[T_AMB], semantics="located",
                           outputs={"x": 1})


def build_separate(band: float) -> Diagram:
    """Room (plant block) and thermostat (controller automaton) as two blocks."""
    room = ODEBlock("room", lambda t, x, u: np.array([-A * (x[0] - T_AMB) + Q * u["heater"][0]]),
                    [T_AMB], {"heater": 1})
    guard = lambda t, x, u: u["T"][0] - T_SET  # noqa: E731
    modes = [Mode("ON", output=lambda t, x, u: {"heater": np.ones(1)}),
             Mode("OFF", output=lambda t, x, u: {"heater": np.zeros(1)})]
    edges = [Edge("ON", "OFF", guard, direction=+1, hysteresis=band, name="switch_off"),
             Edge("OFF", "ON", guard, direction=-1, hysteresis=band, name="switch_on")]
    ctrl = HybridAutomaton("thermostat", modes, edges, "ON", semantics="located",
                           inputs={"T": 1}, outputs={"heater": 1}, feedthrough=True)
    d = Diagram([room, ctrl])
    d.connect("room.y", "thermostat.T")
    d.connect("thermostat.heater", "room.heater")
    return d


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--no-band", action="store_true", help="switch on one threshold (Zeno)")
    ap.add_argument("--t-stop", type=float, default=120.0, help="end time in s (default 120)")
    ap.add_argument("--step", type=float, default=0.01, help="master step in s (default 0.01)")
    ap.add_argument("--separate", action="store_true",
                    help="room and thermostat as two blocks (master event location)")
    ap.add_argument("--no-locate", action="store_true",
                    help="with --separate: guards seen at communication points only")
    args = ap.parse_args(argv)
    band = 0.0 if args.no_band else 1.0
    if args.separate:
        master = Master(build_separate(band), args.step, event_location=not args.no_locate)
    else:
        master = Master(Diagram([build(band)]), args.step)
    try:
        trace = master.run(args.t_stop)
    except ZenoError as exc:
        result: dict[str, object] = {
            "zeno_error": str(exc), "t": exc.t, "block": exc.block, "band": band,
            "jumps_before_error": len(exc.trace.jumps) if exc.trace else None}
    else:
        times = [j.t for j in trace.jumps]
        exact = analytic_switches(args.t_stop, band)
        result = {"switch_times": times, "analytic": exact, "band": band,
                  "layout": "separate" if args.separate else "one automaton",
                  "event_location": bool(args.separate and not args.no_locate),
                  "max_abs_error_s": max(abs(a - b) for a, b in zip(times, exact, strict=True))
                  if len(times) == len(exact) else None}
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
