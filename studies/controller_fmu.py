"""``hycosim fmu export-controller``: a scenario's attitude controller as an FMI 2.0
co-simulation FMU (pythonfmu), so that another tool can run it against its own plant.

The FMU (``studies/fmu_templates/attitude_controller.py``) runs the attitude loop of
one agent, :func:`attitude_loop`: a :class:`~automaton.Diagram` of
:class:`AttitudeError` (xi from the 12-state and the attitude reference), the
controller of ``--mode`` (any registered architecture that can run as the attitude
loop, :func:`studies.controllers.attitude_kinds`: today the hybrid switch, the MPC, the
tube MPC, the PD and the LQR, built by its registered factory from the scenario; with
``controller.offset_free`` also the :class:`DisturbanceEstimator`) and the
:class:`Mixer` that turns the total thrust and the torque into rotor thrusts, stepped
as one block by :class:`automaton.Subsystem` with hycosim's own master passes. So the
FMU in closed loop with the quadrotor FMU gives the trajectory of the Python loop, and
an importer that sets the inputs and reads the outputs several times at one
communication point gets what one output pass with its last inputs gives. Its integer
output ``mode`` is the registered ``mode_code`` of the controller acting (the hybrid's:
that of its active mode, MPC 0 or TUBE 1).

The communication points must lie on the controller's grid ``t0 + k dt`` (the FMU's
default experiment declares ``dt`` as its step); a step of several ``dt`` runs that many
controller samples with the inputs held.

The FMU runs hycosim's Python code with the Python interpreter of the process
that loads it (pythonfmu): hycosim (and pythonfmu's runtime, embedded in the FMU)
must be importable there, and a kind registered outside :mod:`studies.controllers`
must be registered there too. Building needs ``pip install 'hycosim[pythonfmu]'``.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping

import numpy as np
from hycosim.automaton import Diagram, Subsystem
from hycosim.automaton.exceptions import HycosimError, ParameterError, did_you_mean
from hycosim.components.quadrotor.constants import DEFAULTS, STATE_NAMES

if TYPE_CHECKING:
    from .scenario import Scenario

__all__ = ["INPUTS", "OUTPUTS", "SCRIPT", "attitude_loop", "controller_config",
           "export_controller_fmu", "loop_outputs", "mode_code", "modes", "set_loop_inputs"]

SCRIPT = Path(__file__).resolve().parent / "fmu_templates" / "attitude_controller.py"
_MARK = "CONFIG = None  # the exporter replaces this line by the scenario's design"
_REFS = ("phi_ref", "theta_ref", "psi_ref")
#: The FMU's real inputs: the plant's 12 states, the attitude reference, the total thrust.
INPUTS = (*STATE_NAMES, *_REFS, "f_t")
#: The FMU's outputs: rotor thrusts, commanded torque (real) and the integer mode, last.
OUTPUTS = ("T1", "T2", "T3", "T4", "tau1", "tau2", "tau3", "mode")


def modes() -> tuple[str, ...]:
    """The controllers ``--mode`` can export: the registered kinds that can run as the
    attitude loop (:func:`studies.controllers.attitude_kinds`)."""
    from .controllers import attitude_kinds

    return attitude_kinds()


def controller_config(sc: Scenario, mode: str) -> dict[str, Any]:
    """What the FMU needs of a loaded scenario ``sc``: a dict of plain literals."""
    from .scenario import plain

    allowed = modes()
    if mode not in allowed:
        raise ParameterError(f"`mode` must be one of {allowed}; got {mode!r}"
                             f"{did_you_mean(str(mode), allowed)}.")
    from .controllers import architecture

    arch = architecture(mode)
    # what the `mode` output can read, for the FMU's description of it
    codes = {k: architecture(k).mode_code for k in (arch.uses if arch.switched else (mode,))}
    return {"scenario": sc.name, "mode": mode, "dt": float(sc.dt),
            "mode_codes": {k: c for k, c in codes.items() if c is not None},
            "controller": plain(sc.controller),
            "disturbance": {"tube_noise_bound": list(sc.disturbance.tube_noise_bound)},
            "plant": {k: float(getattr(sc.plant, k)) for k in DEFAULTS}}


def attitude_loop(config: dict) -> Subsystem:
    """The attitude loop of one agent as a :class:`~automaton.Subsystem` stepped at the
    scenario's ``dt``: inputs ``state`` (12), ``attitude_ref`` (3) and ``f_t`` (1);
    outputs ``thrusts`` (4) and ``torque`` (3); the controller is its block ``ctrl``.

    Parameters
    ----------
    config : dict
        From :func:`controller_config`.
    """
    from hycosim.components.quadrotor.attitude import AttitudeError
    from hycosim.components.quadrotor.mixer import Mixer
    from hycosim.components.quadrotor.plant import QuadrotorParams
    from hycosim.studies.builder import attitude_controller, estimator
    from hycosim.studies.controllers import architecture
    from hycosim.studies.scenario import scenario_from_dict

    params, dt = QuadrotorParams(**config["plant"]), config["dt"]
    data = {k: config[k] for k in ("dt", "controller", "disturbance", "plant")}
    sc = scenario_from_dict({**data, "controller": {**data["controller"], "kind": config["mode"]}})
    command = f"ctrl.{architecture(sc.controller.kind).command}"
    d = Diagram([AttitudeError("err", dt),
                 attitude_controller("ctrl", sc, params, None),
                 Mixer("mixer", params)])
    d.connect("err.xi", "ctrl.x")  # an attitude-loop kind reads the error on `x`
    d.connect(command, "mixer.torque")
    estimator(d, sc, params, "", None)  # with controller.offset_free
    loop = Subsystem("attitude", d, inputs={"state": "err.state",
                                            "attitude_ref": "err.attitude_ref",
                                            "f_t": "mixer.f_t"},
                     outputs={"thrusts": "mixer.thrusts", "torque": command}, step=dt)
    mode_code(loop, config["mode"])  # a switch whose modes have no codes fails here
    return loop


def set_loop_inputs(loop: Subsystem, values: Mapping[str, float]) -> None:
    """Set ``loop``'s inputs from the FMU's scalar inputs :data:`INPUTS`."""
    loop.u["state"] = np.array([values[n] for n in STATE_NAMES], dtype=float)
    loop.u["attitude_ref"] = np.array([values[n] for n in _REFS], dtype=float)
    loop.u["f_t"] = np.array([values["f_t"]], dtype=float)


def _mode_codes(mode: str, ctrl) -> list[int]:
    """The ``mode`` output of the exported kind ``mode`` in each mode of its block
    ``ctrl``: one code, its registered ``mode_code``; a switched kind's, one per mode,
    that of the kind the mode is named for (the hybrid's ``MPC`` and ``TUBE``: ``mpc``'s
    and ``tube``'s)."""
    from hycosim.automaton.family import HybridFamily
    from hycosim.studies.controllers import architecture

    arch = architecture(mode)
    if not arch.switched:
        if arch.mode_code is None:  # only a kind that is no attitude loop has none
            raise ParameterError(f"`mode` must be one of {modes()}; got {mode!r}.")
        return [arch.mode_code]
    if not isinstance(ctrl, HybridFamily):
        raise HycosimError(f"controller kind {mode!r} switches but its factory built a "
                           f"{type(ctrl).__name__}, which has no modes.")
    used = {k.upper(): architecture(k).mode_code for k in arch.uses}
    bad = [q for q in ctrl.mode_names if used.get(q) is None]
    if bad:
        raise HycosimError(f"controller kind {mode!r}: its modes {bad} name none of the kinds "
                           f"it uses that have a `mode_code` ({sorted(used)}); the FMU "
                           f"cannot report them.")
    return [c for q in ctrl.mode_names if (c := used[q]) is not None]


def mode_code(loop: Subsystem, mode: str) -> int:
    """The FMU's output ``mode`` now, for ``loop`` of :func:`attitude_loop` exporting
    the kind ``mode``: the registered ``mode_code`` of the controller acting (for a
    switched kind, of its active mode)."""
    from hycosim.automaton.family import HybridFamily
    from hycosim.studies.controllers import architecture

    ctrl = loop.diagram.blocks["ctrl"]
    codes = _mode_codes(mode, ctrl)  # one per mode of a switch (checked to be a family)
    if architecture(mode).switched and isinstance(ctrl, HybridFamily):
        return codes[int(ctrl.mode_index[0])]
    return codes[0]


def loop_outputs(loop: Subsystem, mode: str) -> dict[str, float]:
    """The FMU's outputs :data:`OUTPUTS` from ``loop``'s last output pass; ``mode`` (the
    exported kind) gives the integer output ``mode`` (:func:`mode_code`)."""
    T, tau = loop.y["thrusts"], loop.y["torque"]
    return {**{f"T{i + 1}": float(T[i]) for i in range(4)},
            **{f"tau{i + 1}": float(tau[i]) for i in range(3)},
            "mode": mode_code(loop, mode)}


def export_controller_fmu(scenario: str | Path, mode: str = "hybrid",
                          out: str | Path | None = None) -> Path:
    """Build the attitude controller of ``scenario`` (a built-in name or a TOML file) in
    ``mode`` as ``hycosim_attitude_<scenario>_<mode>.fmu`` in the folder ``out``
    (created if missing; default the current working folder, never the installed
    package); return its path.

    Raises
    ------
    ParameterError
        For an unknown scenario or mode.
    HycosimError
        When pythonfmu is not installed.
    """
    from hycosim.studies.scenario import load_scenario

    sc = load_scenario(scenario)
    config = controller_config(sc, mode)
    attitude_loop(config)  # a design that fails, fails here rather than inside the FMU
    try:
        from pythonfmu.builder import FmuBuilder  # type: ignore[import-untyped]
    except ImportError:
        raise HycosimError("exporting a controller needs pythonfmu: "
                           "pip install 'hycosim[pythonfmu]'") from None
    out = Path(out) if out is not None else Path.cwd()
    out.mkdir(parents=True, exist_ok=True)
    safe = "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in sc.name)
    target = out / f"hycosim_attitude_{safe}_{mode}.fmu"
    text = SCRIPT.read_text()
    if _MARK not in text:
        raise HycosimError(f"{SCRIPT} lost its CONFIG line; cannot embed the design.")
    # pythonfmu imports the FMU's module by its file name into the loading process: a name
    # of its own per design, so two exported controllers can run side by side
    digest = hashlib.sha256(repr(config).encode()).hexdigest()[:12]
    with tempfile.TemporaryDirectory(prefix="hycosim-ctrl-") as tmp:
        script = Path(tmp) / f"hycosim_attitude_{digest}.py"
        script.write_text(text.replace(_MARK, f"CONFIG = {config!r}"))
        part = out / f".{target.stem}.part.fmu"  # same folder: an atomic rename
        try:
            FmuBuilder.build_FMU(script, dest=part)
            os.replace(part, target)
        finally:
            part.unlink(missing_ok=True)
    return target
