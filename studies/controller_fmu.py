"""``hycosim fmu export-controller``: a scenario's attitude controller as an FMI 2.0
co-simulation FMU (pythonfmu), so that another tool can run it against its own plant.

The FMU (``studies/fmu_templates/attitude_controller.py``) holds the blocks of the Python
attitude loop of one agent, :class:`AttitudeLoop`: :class:`AttitudeError` (xi from
the 12-state and the attitude reference), the controller of ``--mode`` (the hybrid
switch of :func:`attitude_switch`, :class:`MPCController` or
:class:`TubeController`, designed by :func:`studies.builder.controllers`
from the scenario; with ``controller.offset_free`` also the
:class:`DisturbanceEstimator`) and the :class:`Mixer` that turns the total thrust
and the torque into rotor thrusts. It steps them in the order and at the times
hycosim's master does, so the FMU in closed loop with the quadrotor FMU gives the
trajectory of the Python loop.

The FMU runs hycosim's Python code with the Python interpreter of the process
that loads it (pythonfmu): hycosim (and pythonfmu's runtime, embedded in the FMU)
must be importable there. Building needs ``pip install 'hycosim[pythonfmu]'``.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from automaton.exceptions import HycosimError, ParameterError, did_you_mean

__all__ = ["MODES", "SCRIPT", "AttitudeLoop", "controller_config", "export_controller_fmu"]

#: The controllers ``--mode`` can export.
MODES = ("hybrid", "mpc", "tube")
SCRIPT = Path(__file__).resolve().parent / "fmu_templates" / "attitude_controller.py"
_MARK = "CONFIG = None  # the exporter replaces this line by the scenario's design"
_PLANT = ("m", "Ixx", "Iyy", "Izz", "l", "C", "t_max", "g")
_STATES = ("x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi", "dphi", "dtheta", "dpsi")
_REFS = ("phi_ref", "theta_ref", "psi_ref")


def controller_config(sc: dict, mode: str) -> dict[str, Any]:
    """What the FMU needs of a loaded scenario ``sc``: a dict of plain literals."""
    if mode not in MODES:
        raise ParameterError(f"`mode` must be one of {MODES}; got {mode!r}"
                             f"{did_you_mean(str(mode), MODES)}.")
    return {"scenario": sc["name"], "mode": mode, "dt": float(sc["dt"]),
            "controller": dict(sc["controller"]),
            "disturbance": {"tube_noise_bound": list(sc["disturbance"]["tube_noise_bound"])},
            "plant": {k: float(sc["plant"][k]) for k in _PLANT}}


class AttitudeLoop:
    """The Python blocks of one agent's attitude loop, driven like hycosim's master
    drives them: :meth:`read` is the output pass at ``t`` (from the inputs set
    then), :meth:`step` the step pass.

    Parameters
    ----------
    config : dict
        From :func:`controller_config`.
    t0 : float
        Start time; the controller samples at ``t0 + k dt``.
    """

    def __init__(self, config: dict, t0: float = 0.0):
        from components.control.blocks import (DisturbanceEstimator, MPCController,
                                               TubeController)
        from components.quadrotor.attitude import (MODE_CODES, AttitudeError,
                                                   attitude_error_model, attitude_switch)
        from components.quadrotor.mixer import Mixer
        from components.quadrotor.plant import QuadrotorParams
        from studies.builder import controllers

        params = QuadrotorParams(**config["plant"])
        dt, c, mode = config["dt"], config["controller"], config["mode"]
        mpc, tube, _, _ = controllers(config, params)
        self.ctrl: Any  # the switch, or one controller
        if mode == "hybrid":
            self.ctrl = attitude_switch("ctrl", mpc, tube, dt, eps=c["eps"],
                                        hysteresis=c["hysteresis"], dwell=c["dwell"])
        elif mode == "mpc":
            self.ctrl = MPCController("ctrl", mpc, period=dt)
        else:
            self.ctrl = TubeController("ctrl", tube, period=dt)
        self._mode = None if mode == "hybrid" else MODE_CODES["MPC" if mode == "mpc" else "TUBE"]
        self.err = AttitudeError("err", dt)
        self.est = None
        if c["offset_free"]:
            A, B = attitude_error_model(params.inertia, dt)
            self.est = DisturbanceEstimator("dist", A, B, gain=c["estimator_gain"], period=dt)
        self.mixer = Mixer("mixer", params)
        self.sampled = [b for b in (self.err, self.est, self.ctrl) if b is not None]
        self.t0, self.dt = float(t0), float(dt)
        for b in (*self.sampled, self.mixer):
            b.initialize(self.t0)
        self._key: tuple | None = None
        self._snap: list | None = None
        self.values: dict[str, float] = {}

    def _grid(self, t: float) -> tuple[float, bool]:
        """``t`` snapped to the sample grid when it is on it (an importer's time may
        be a sum of steps, an ulp away from ``t0 + k dt``), and whether it is."""
        k = (t - self.t0) / self.dt
        if abs(k - round(k)) <= 1e-9 * max(1.0, abs(k)):
            return self.t0 + round(k) * self.dt, True
        return t, False

    def read(self, t: float, inputs: dict[str, float]) -> dict[str, float]:
        """The outputs at ``t`` for ``inputs`` (computed once per time and inputs)."""
        t, grid = self._grid(t)
        key = (t, tuple(inputs.values()))
        if key == self._key:
            return self.values
        if grid:
            if self._key is not None and self._key[0] == t:  # new inputs at the same time
                for b, s in zip(self.sampled, self._snap or []):
                    b.set_state(s)
            else:
                self._snap = [b.get_state() for b in self.sampled]
            self.err.u["state"] = np.array([inputs[n] for n in _STATES])
            self.err.u["attitude_ref"] = np.array([inputs[n] for n in _REFS])
            self.err.output(t)
            self.ctrl.u["x"] = self.err.y["xi"]
            if self.est is not None:
                self.est.u["x"] = self.err.y["xi"]
                self.est.output(t)
                self.ctrl.u["d"] = self.est.y["d"]
            self.ctrl.output(t)
        self.mixer.u["f_t"] = np.array([inputs["f_t"]])
        self.mixer.u["torque"] = self.ctrl.y["u"]
        self.mixer.output(t)
        T, tau = self.mixer.y["thrusts"], self.ctrl.y["u"]
        mode = self._mode if self._mode is not None else int(np.ravel(self.ctrl.mode_index)[0])
        self.values = {**{f"T{i + 1}": float(T[i]) for i in range(4)},
                       **{f"tau{i + 1}": float(tau[i]) for i in range(3)}, "mode": mode}
        self._key = key
        return self.values

    def step(self, t: float, h: float, inputs: dict[str, float]) -> None:
        """The step pass from ``t`` by ``h``; the sampled blocks step on their grid."""
        self.read(t, inputs)
        t, grid = self._grid(t)
        if grid:
            if self.est is not None:
                self.est.u["u"] = self.ctrl.y["u"]
            for b in self.sampled:
                b.do_step(t, self.dt)
        self.mixer.do_step(t, h)
        self._key = None  # the next read is a new output pass


def export_controller_fmu(scenario: str | Path, mode: str = "hybrid",
                          out: str | Path | None = None) -> Path:
    """Build the attitude controller of ``scenario`` (a built-in name or a TOML file) in
    ``mode`` as ``hycosim_attitude_<scenario>_<mode>.fmu`` in ``out`` (default
    ``fmus/build``); return its path.

    Raises
    ------
    ParameterError
        For an unknown scenario or mode.
    HycosimError
        When pythonfmu is not installed.
    """
    from fmus.build import BUILD_DIR
    from studies.scenario import load_scenario

    sc = load_scenario(scenario)
    config = controller_config(sc, mode)
    AttitudeLoop(config)  # a design that fails, fails here rather than inside the FMU
    try:
        from pythonfmu.builder import FmuBuilder  # type: ignore[import-untyped]
    except ImportError:
        raise HycosimError("exporting a controller needs pythonfmu: "
                           "pip install 'hycosim[pythonfmu]'") from None
    out = Path(out) if out is not None else BUILD_DIR
    out.mkdir(parents=True, exist_ok=True)
    safe = "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in sc["name"])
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
