"""Tutorial: swap your own quadrotor FMU in for hycosim's plant.

Any FMI 2.0 or 3.0 co-simulation FMU can be the plant of the formation, as long
as it follows hycosim's conventions (README, "Commands"; docs/model.md): the 12
states x, y, z, vx, vy, vz, phi, theta, psi, dphi, dtheta, dpsi (m, m/s, rad,
rad/s) and four rotor thrusts (N) in the rotor order of eqs. (6)-(9). The
scenario's ``[plant]`` table maps your FMU's variable names onto them.

Here "your FMU" is hycosim's Python plant exported with pythonfmu
(``fmus/pythonfmu/quadrotor_py.py``): its initial-state parameters are named
``init_x``... and it has no noise or disturbance inputs. Run it from the
repository root (needs ``pip install 'hycosim[pythonfmu]'``)::

    python docs/tutorials/swap_fmu.py [--out DIR]

On the command line the same run is ``hycosim run swap.toml --plant MyQuad.fmu``.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # run from a clone

from hycosim.automaton.exceptions import ParameterError  # noqa: E402
from hycosim.fmus.pythonfmu_build import build_python_fmu  # noqa: E402
from hycosim.studies.scenario import load_scenario  # noqa: E402
from hycosim.studies.simulation import simulate_scenario  # noqa: E402

STATES = ["x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi", "dphi", "dtheta", "dpsi"]


def main(out: Path) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    fmu = build_python_fmu(out)  # 1. your FMU

    # 2. The scenario maps the FMU's names. Noise and disturbances must stay off: this
    #    FMU has no inputs for them (configuring them anyway is an error, not a silent drop).
    initial = ", ".join(f'"init_{s}"' for s in STATES)
    scenario = out / "swap.toml"
    scenario.write_text(f"""name = "swap"
duration = 1.0
[plant]
fmu_thrusts = ["T1", "T2", "T3", "T4"]
fmu_states = [{", ".join(f'"{s}"' for s in STATES)}]
fmu_noise = []
fmu_disturbance = []
fmu_initial_states = [{initial}]
""")
    over = {"plant.kind": "fmu", "plant.fmu": str(fmu)}

    # 3. A mistake is caught before the run. Say our controller assumes 2.2 kg while the
    #    FMU's mass parameter is 2.0 kg: the hover-trim check sees the FMU climb.
    try:
        simulate_scenario(load_scenario(scenario, {**over, "plant.m": 2.2}))
    except ParameterError as exc:
        print(f"caught: {exc}")

    # 4. Either set [plant] m to the FMU's mass, or pass the mass to the FMU.
    sc = load_scenario(scenario, {**over, "plant.m": 2.2, "plant.fmu_parameters": {"m": 2.2}})
    trace, summary, _ = simulate_scenario(sc)
    ref, _, _ = simulate_scenario(load_scenario(scenario, {"plant.m": 2.2}))  # Python plant
    diff = max(float(np.max(np.abs(trace[f"agent{i}.state"] - ref[f"agent{i}.state"])))
               for i in range(4))
    print(f"FMU plant: RMS position error {np.round(summary['metrics']['rms_position_error_m'], 4)}"
          f" m; largest state difference to the Python plant {diff:.2e}")

    # 5. The results in the formats you use.
    for fmt in ("csv", "mat"):
        print(f"wrote {trace.save(out / 'swap-trace', fmt)}")
    return {"max_state_difference": diff, "summary": summary}


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=None, help="output folder (default: a temporary one)")
    a = ap.parse_args()
    main(Path(a.out) if a.out else Path(tempfile.mkdtemp(prefix="hycosim-swap-")))
