"""The formation's plant as FMUs: hycosim's own quadrotor FMU (built on demand into the
user cache) or the user's, its variables mapped and checked by the scenario's
``[plant]`` keys."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .scenario import Scenario

__all__ = ["FMU_KEYS", "fmu_plant", "own_fmu"]


#: The [plant] keys that name FMU variables: (kind for the unit check, allowed causalities).
FMU_KEYS = {"fmu_thrusts": ("thrusts", ("input",)), "fmu_states": ("states", ("output",)),
             "fmu_noise": ("noise", ("input",)), "fmu_disturbance": ("disturbance", ("input",)),
             "fmu_initial_states": ("initial_states", ("parameter", "input")),
             "fmu_parameters": ("parameters", ("parameter", "input"))}


def own_fmu(fmi: int) -> Path:
    """hycosim's quadrotor FMU for FMI ``fmi``, built on first use into the user cache
    (``$XDG_CACHE_HOME/hycosim/fmus/<hash>/``, else ``~/.cache``), never into the installed
    package: the hash covers its C sources and generated tables, so a changed model gets
    its own build. Where the cache cannot be written it is built into a temporary folder
    that lives as long as the process."""
    import hashlib
    import os

    from hycosim.automaton.exceptions import ParameterError
    from hycosim.components.quadrotor.native import SOURCE_DIR
    from hycosim.fmus import build, generate
    from hycosim.fmus.models import MODELS

    here = Path(build.__file__).parent
    spec = MODELS["quadrotor"]
    h = hashlib.sha256(f"fmi{fmi}".encode())
    for text in (*generate.c_tables(spec), {2: generate.md2, 3: generate.md3}[fmi](spec)):
        h.update(text.encode())
    for d in (here / "common", here / "models" / "quadrotor", Path(SOURCE_DIR)):
        for f in sorted(d.glob("*.[ch]")):
            h.update(f.name.encode() + f.read_bytes())
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    folder = Path(base) / "hycosim" / "fmus" / h.hexdigest()[:16]
    target = folder / f"quadrotor-fmi{fmi}.fmu"
    if target.is_file():
        return target
    try:
        return build.build_fmu(fmi, folder)
    except ParameterError:  # the cache cannot be written: a folder of this process
        import atexit
        import tempfile

        tmp = tempfile.mkdtemp(prefix="hycosim-fmu-")
        atexit.register(shutil.rmtree, tmp, ignore_errors=True)
        return build.build_fmu(fmi, tmp)


def fmu_plant(sc: Scenario, params, x0, array_ports: bool = False):
    """The formation's plant as N FMU instances (our quadrotor FMU by default).

    Before the run the mapping is checked (missing variables, declared units)
    and, unless ``plant.fmu_check`` is false, the hover-trim check of
    :func:`components.quadrotor.fmu_fleet.check_hover_trim` runs on one
    instance; each names the scenario key to fix.
    """
    from hycosim.components.fmi.block import read_description
    from hycosim.components.quadrotor.fmu_fleet import (
        FMUFleet,
        check_fmu_units,
        check_fmu_variables,
        check_hover_trim,
    )

    p = sc.plant
    path = p.fmu
    if not path:
        path = own_fmu(p.fmu_version)
    own = {k: getattr(params, k) for k in ("m", "Ixx", "Iyy", "Izz", "l", "C", "t_max", "g")} \
        if not p.fmu else {}
    start = {**own, **p.fmu_parameters}
    mapped = {k: list(start) if k == "fmu_parameters" else getattr(p, k) for k in FMU_KEYS}
    key = {k: f"scenario key `plant.{k}`" for k in FMU_KEYS}
    md, name = read_description(path), f"the FMU {Path(path).name!r}"
    check_fmu_variables(md, {key[k]: (mapped[k], c) for k, (_, c) in FMU_KEYS.items()}, name)
    check_fmu_units(md, {key[k]: (kind, mapped[k]) for k, (kind, _) in FMU_KEYS.items()}, name)
    fleet = FMUFleet("plant", path, sc.formation.agents, params, x0,
                     thrusts=p.fmu_thrusts, states=p.fmu_states, noise=p.fmu_noise,
                     disturbance=p.fmu_disturbance, initial_states=p.fmu_initial_states,
                     parameters=start, array_ports=array_ports)
    if p.fmu_check:
        check_hover_trim(path, params, thrusts=p.fmu_thrusts, states=p.fmu_states,
                         initial_states=p.fmu_initial_states, noise=p.fmu_noise,
                         disturbance=p.fmu_disturbance, parameters=start, dt=sc.dt,
                         where={"thrusts": key["fmu_thrusts"], "states": key["fmu_states"],
                                "initial_states": "`plant.fmu_initial_states`",
                                "mass": "scenario key `plant.m`"})
    return fleet
