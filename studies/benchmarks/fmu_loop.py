"""The master's cost on a two-FMU loop against a plain fmpy loop, in one process.

The loop is our ``crane`` and ``ctrl`` FMUs (FMI 2.0 co-simulation, Modelica-style
names, fmus/models.py): ``crane.sensor.y[1]`` -> ``ctrl.meas.y[1]``,
``crane.sensor.y[2]`` -> ``ctrl.meas.y[2]``, ``ctrl.act.f`` -> ``crane.f.u[1]``
through a linear transformation (factor 0.5, offset 0.1) on the wire, an
algebraic loop (both have direct feedthrough), so both run Jacobi:

- hycosim: ``FMUBlock`` on each FMU with its FMI names as ports, ``Master(...,
  scheme="jacobi")`` recording every output (5 signals);
- plain fmpy: a loop over two ``fmpy.fmi2.FMU2Slave`` with one ``getReal``, one
  ``setReal`` and one ``doStep`` per FMU per step, recording the same 5 values per
  step into a preallocated array, the transformation applied in the loop.

Both give the same trace (checked to 0.0). Rounds alternate between the two; the
report is the median per macro step of each and the median of the per-round
ratios, in CPU time of this process (``time.process_time``: a shared machine's
other processes then inflate both sides alike rather than whichever round they
preempt). Absolute microseconds depend on the machine; the ratio, measured back
to back in one process, is what to compare.

    python studies/benchmarks/fmu_loop.py [--steps 20000] [--rounds 7]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time

import numpy as np
from hycosim.automaton import Diagram, Master
from hycosim.components.fmi import FMUBlock
from hycosim.components.fmi.ssp import LinearTransform
from hycosim.fmus.build import build_model

FACTOR, OFFSET = 0.5, 0.1
H = 1e-3


def hycosim_loop(crane, ctrl, steps: int):
    """The loop as a hycosim diagram; returns (trace as an array, seconds)."""
    d = Diagram([FMUBlock("crane", crane), FMUBlock("ctrl", ctrl)])
    d.connect("crane.sensor.y[1]", "ctrl.meas.y[1]")
    d.connect("crane.sensor.y[2]", "ctrl.meas.y[2]")
    d.connect("ctrl.act.f", "crane.f.u[1]", transform=LinearTransform(FACTOR, OFFSET))
    m = Master(d, H, scheme="jacobi", progress=False)
    t0 = time.process_time()
    tr = m.run(steps * H)
    wall = time.process_time() - t0
    names = ["crane.body.x", "crane.body.v", "crane.sensor.y[1]", "crane.sensor.y[2]",
             "ctrl.act.f"]
    return np.column_stack([tr[n][:, 0] for n in names]), wall


def fmpy_loop(crane, ctrl, steps: int):
    """The same loop written directly on fmpy (Jacobi: both FMUs read the values
    exchanged at the last communication point); returns (array, seconds)."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    fmus, vrs = [], []
    for path, name in ((crane, "crane"), (ctrl, "ctrl")):
        md = read_model_description(path)
        v = {x.name: x.valueReference for x in md.modelVariables}
        f = FMU2Slave(guid=md.guid, unzipDirectory=extract(path),
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
        f.instantiate()
        f.setupExperiment(startTime=0.0)
        f.enterInitializationMode()
        f.exitInitializationMode()
        fmus.append(f)
        vrs.append(v)
    (fc, vc), (fk, vk) = zip(fmus, vrs, strict=True)
    c_out = [vc[n] for n in ("body.x", "body.v", "sensor.y[1]", "sensor.y[2]")]
    c_in, k_in, k_out = [vc["f.u[1]"]], [vk["meas.y[1]"], vk["meas.y[2]"]], [vk["act.f"]]
    u_c, u_k = [0.0], [0.0, 0.0]
    out = np.empty((steps + 1, 5))
    t0 = time.process_time()
    fc.setReal(c_in, u_c)
    fk.setReal(k_in, u_k)
    for k in range(steps + 1):
        t = k * H
        yc = fc.getReal(c_out)
        yk = fk.getReal(k_out)
        out[k, :4] = yc
        out[k, 4] = yk[0]
        if k == steps:
            break
        u_c = [FACTOR * yk[0] + OFFSET]
        u_k = [yc[2], yc[3]]
        fc.setReal(c_in, u_c)
        fk.setReal(k_in, u_k)
        fc.doStep(t, H)
        fk.doStep(t, H)
    wall = time.process_time() - t0
    for f in fmus:
        f.terminate()
        f.freeInstance()
    return out, wall


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--rounds", type=int, default=7)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        crane, ctrl = (str(build_model(n, 2, tmp)) for n in ("crane", "ctrl"))
        ours, base, ratios = [], [], []
        a, _ = hycosim_loop(crane, ctrl, 200)
        b, _ = fmpy_loop(crane, ctrl, 200)
        same = float(np.max(np.abs(a - b)))
        for r in range(args.rounds):
            if r % 2:
                _, w_base = fmpy_loop(crane, ctrl, args.steps)
                _, w_ours = hycosim_loop(crane, ctrl, args.steps)
            else:
                _, w_ours = hycosim_loop(crane, ctrl, args.steps)
                _, w_base = fmpy_loop(crane, ctrl, args.steps)
            ours.append(w_ours / args.steps * 1e6)
            base.append(w_base / args.steps * 1e6)
            ratios.append(w_ours / w_base)
    out = {"steps": args.steps, "rounds": args.rounds,
           "max_abs_difference": same,
           "hycosim_us_per_step": float(np.median(ours)),
           "fmpy_us_per_step": float(np.median(base)),
           "ratio_median": float(np.median(ratios)),
           "ratios": [round(x, 3) for x in ratios]}
    print(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main()
