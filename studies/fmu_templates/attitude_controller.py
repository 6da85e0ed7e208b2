"""A hycosim attitude controller of a scenario (a registered kind that can run as the
attitude loop: the hybrid switch, MPC, tube-MPC, PD, LQR, ...) as an FMI 2.0
co-simulation FMU, exported with pythonfmu by ``hycosim fmu export-controller``
(:mod:`studies.controller_fmu`).

Inputs: the plant's 12 states (``x`` .. ``dpsi``), the attitude reference
(``phi_ref``, ``theta_ref``, ``psi_ref``, rad) and the total thrust ``f_t`` (N,
start: hover). Outputs: the rotor thrusts ``T1`` .. ``T4`` (N, saturated to
[0, t_max]), the commanded torque ``tau1`` .. ``tau3`` (N m) and ``mode``, the
registered ``mode_code`` of the controller acting (the hybrid's active mode: 0 MPC,
1 TUBE). The outputs depend directly on the inputs: they are computed when read,
from the inputs set at the current communication point, by hycosim's engine
(:func:`studies.controller_fmu.attitude_loop`, an :class:`automaton.Subsystem`).
Communication points lie on the scenario's ``dt`` grid (the default experiment's
step); the controller samples there.

The design (the scenario's numbers) is the ``CONFIG`` literal the exporter writes
into its copy of this module. The FMU runs hycosim's Python code, so the Python
that loads it must have hycosim installed.
"""

from xml.etree.ElementTree import SubElement

from hycosim.studies.controller_fmu import (
    INPUTS,
    OUTPUTS,
    attitude_loop,
    loop_outputs,
    set_loop_inputs,
)
from pythonfmu import DefaultExperiment, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real

CONFIG = None  # the exporter replaces this line by the scenario's design


class HycosimAttitude(Fmi2Slave):
    author = "hycosim"
    description = "hycosim attitude controller" + (f" ({CONFIG['mode']})" if CONFIG else "")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        if CONFIG is None:
            raise RuntimeError("build this FMU with `hycosim fmu export-controller`")
        self._config = CONFIG
        p = CONFIG["plant"]
        self.default_experiment = DefaultExperiment(start_time=0.0, step_size=CONFIG["dt"])
        self._in = dict.fromkeys(INPUTS, 0.0)
        self._in["f_t"] = float(p["m"]) * float(p["g"])
        for n in INPUTS:
            self.register_variable(Real(n, causality=Fmi2Causality.input, start=self._in[n],
                                        getter=lambda n=n: self._in[n],
                                        setter=lambda v, n=n: self._set(n, v)))
        for n in OUTPUTS[:-1]:
            self.register_variable(Real(n, causality=Fmi2Causality.output,
                                        getter=lambda n=n: self._read(n)))
        codes = ", ".join(f"{c} {k}" for k, c in CONFIG.get("mode_codes", {}).items())
        self.register_variable(Integer("mode", causality=Fmi2Causality.output,
                                       variability=Fmi2Variability.discrete,
                                       description=f"the controller acting: {codes}",
                                       getter=lambda: self._read("mode")))
        self._loop = None
        self._values = None  # the outputs of the current inputs, once computed
        self._t = 0.0

    def to_xml(self, model_options=dict()):  # noqa: B006 (pythonfmu's signature)
        # pythonfmu lists the outputs but not the initial unknowns FMI 2.0 requires of
        # outputs computed at initialisation: every output, depending on every input
        root = super().to_xml(model_options)
        structure = root.find("ModelStructure")
        initial = SubElement(structure, "InitialUnknowns")
        for i, v in enumerate(self.vars.values()):
            if v.causality == Fmi2Causality.output:
                SubElement(initial, "Unknown", attrib=dict(index=str(i + 1)))
        return root

    def _set(self, name, value):
        self._in[name] = float(value)
        self._values = None

    def _read(self, name):
        if self._loop is None:
            return 0 if name == "mode" else 0.0
        if self._values is None:
            # the Subsystem rolls back and recomputes when the inputs at this time changed
            set_loop_inputs(self._loop, self._in)
            self._loop.output(self._t)
            self._values = loop_outputs(self._loop, self._config["mode"])
        return self._values[name]

    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self._t = float(start_time)

    def exit_initialization_mode(self):
        self._loop = attitude_loop(self._config)
        self._loop.initialize(self._t)

    def do_step(self, current_time, step_size):
        set_loop_inputs(self._loop, self._in)
        self._loop.do_step(float(current_time), float(step_size))
        self._t = float(current_time) + float(step_size)
        self._values = None
        return True

    def terminate(self):
        if self._loop is not None:
            self._loop.close()
