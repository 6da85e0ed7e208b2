"""Our FMUs' variable tables: one per model generates both modelDescriptions
(FMI 2.0 and 3.0) and the C variable table ``vars.h`` / ``vars.c`` that the
generic wrappers in ``fmus/common`` read, so the model's C file
(``fmus/models/<name>/model.c``) holds only its equations.

``types`` (CS)
    every variable type as input, output (echo, feedthrough) and tunable
    parameter; FMI 3 arrays, one sized by a structural parameter ``n``
``stopper`` (CS)
    ``x`` = time; asks to terminate at ``stop_time``, returns an error status
    at ``fail_time``, Discard at ``discard_time``
``ball`` (ME, CS)
    bouncing ball with a state event (h = 0)
``vdp`` (ME, CS)
    Van der Pol oscillator with a forcing input ``f``
``timer`` (ME)
    sawtooth reset by time events; terminates at ``stop_time``
``crane`` (CS)
    a mass on a spring with Modelica-style names (``body.x``, ``der(body.v)``,
    ``f.u[1]``, ``sensor.y[1]``, ``'h fixed'``); ``sensor.y[1]`` depends directly
    on ``f.u[1]``
``ctrl`` (CS)
    a PD law ``act.f = gain.k[1] ('ref.value' - meas.y[1]) - gain.k[2] meas.y[2]``
    with direct feedthrough: with ``crane`` an algebraic loop
``mass``, ``coupling`` (ME, CS)
    a dual-mass oscillator split in two FMUs: ``mass`` (mass 1 on a wall spring,
    input ``F``, outputs ``x``, ``v``, ``a``; its initial position is calculated
    in initialisation, the rest position ``F / k`` with ``steady`` = 1) and
    ``coupling`` (the spring-damper ``F = c (x2 - x1) + dc (v2 - v1)`` and mass 2,
    inputs ``x1``, ``v1``): their inputs' start values differ from the connected
    values, so only an initialisation across the connections starts them right
``quadrotor`` (CS)
    the D1 quadrotor plant of the study (equations in ``components/quadrotor/native``)
``crasher`` (CS)
    the quadrotor that, past ``crash_time``, kills its process as ``crash_mode``
    says (segfault, abort, hang, ``exit(3)``, SIGKILL, stack overflow): for the
    tests of worker supervision and isolation
``bounce`` (CS, FMI 3.0 only, with Event Mode)
    a bouncing ball integrated by RK4 sub-steps of ``h_int`` with each impact located
    inside the sub-step (the bracket is 1e-14 s wide): with ``eventModeUsed`` and
    ``earlyReturnAllowed`` ``doStep`` returns at the impact with ``eventHandlingNeeded``
    and the impact is taken in ``fmi3UpdateDiscreteStates``; without them the FMU takes
    it inside ``doStep``. It provides intermediate update: when given the callback it
    calls it at the start of every ``doStep`` and after every accepted sub-step and
    impact (``h`` and ``v`` readable there), and returns early at the time the importer
    requests (``updates`` and ``returns`` count both)
``stair`` (CS, FMI 3.0 only, with Event Mode)
    ``y`` rises by ``height`` at every time event ``offset + k period`` (k >= 1), which
    ``fmi3UpdateDiscreteStates`` announces as ``nextEventTime``; with Event Mode
    ``doStep`` stops at it (early when it lies inside the step)
``clocks`` (CS with Event Mode and SE, FMI 3.0 only)
    input Clocks ``periodic`` (constant: interval 0.25 s, shift 0.1 s, priority 0),
    ``countdown`` (its k-th interval is ``countdown_step`` k, priority 1) and ``trigger``
    (triggered, priority 2), and the triggered output Clock ``out``, which ticks at
    every ``out_every``-th tick of ``periodic`` with the clocked output ``y`` = the
    number of ``periodic`` ticks; ``u`` is clocked by ``trigger`` and copied to
    ``last_u`` at its ticks; ``n_*`` count each Clock's ticks, ``last`` names the
    partition that ran last

The co-simulation of ``ball`` and ``vdp`` advances in whole forward-Euler steps
of ``h_fixed`` (a communication step shorter than that leaves the state as it
is), the behaviour of many exporting tools.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from hycosim.components.quadrotor.constants import PARAMETERS, STATE_NAMES, STATE_UNITS

__all__ = ["FMI2_TYPES", "FMI3_TYPES", "MODELS", "QUADROTOR_TOKEN", "QUADROTOR_VARIABLES",
           "ModelSpec", "Var"]

#: Every FMI 3 variable type that can carry a value (clocks excluded).
FMI3_TYPES = ["Float32", "Float64", "Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32",
              "Int64", "UInt64", "Boolean", "String", "Binary", "Enumeration"]
#: The FMI 2 types, named as their FMI 3 counterparts (Real = Float64, Integer = Int32).
FMI2_TYPES = ["Float64", "Int32", "Boolean", "String", "Enumeration"]

#: Items of the enumeration type ``Level`` (name, value).
LEVEL_ITEMS = [("low", -1), ("mid", 0), ("high", 5)]

QUADROTOR_TOKEN = "{hycosim-quadrotor-1}"

_STATES, _UNITS = STATE_NAMES, STATE_UNITS
_PARAMS = [*PARAMETERS,
           ("eta1", 1.0, "1", "efficiency of rotor 1"), ("eta2", 1.0, "1", "efficiency of rotor 2"),
           ("eta3", 1.0, "1", "efficiency of rotor 3"), ("eta4", 1.0, "1", "efficiency of rotor 4"),
           ("h_internal", 0.01, "s", "largest RK4 sub-step inside doStep"),
           ("fail_time", -1.0, "s", "fault injection for testing masters: doStep fails once "
                                    "the step passes this time (< 0: never)")]

#: The quadrotor plant's variables: (name, value reference, causality, variability, start,
#: unit, description)
QUADROTOR_VARIABLES: list[tuple] = (
    [("time", 999, "independent", "continuous", None, "s", "simulation time")]
    + [(n, i, "output", "continuous", None, u, f"state {n}")
     for i, (n, u) in enumerate(zip(_STATES, _UNITS, strict=True))]
    + [(f"T{i + 1}", 100 + i, "input", "continuous", 0.0, "N", f"commanded thrust of rotor {i + 1}")
       for i in range(4)]
    + [(f"n{i + 1}", 104 + i, "input", "continuous", 0.0, "rad/s2",
        f"additive attitude acceleration noise n{i + 1} (eqs. 15-17)") for i in range(3)]
    + [(f"d{i + 1}", 107 + i, "input", "continuous", 0.0, "m/s2",
        f"translational disturbance acceleration along axis {i + 1}") for i in range(3)]
    + [(n, 200 + i, "parameter", "fixed", v, u, d) for i, (n, v, u, d) in enumerate(_PARAMS)]
    + [(f"{n}0", 214 + i, "parameter", "fixed", 0.0, u, f"initial {n}")
       for i, (n, u) in enumerate(zip(_STATES, _UNITS, strict=True))]
)



@dataclass(frozen=True)
class Var:
    """One variable: FMI 3 type name, causality, variability, start (a value or a
    list for arrays), dimensions (ints or names of structural parameters),
    ``copy_of`` (an output that echoes this variable), ``derivative`` (the state
    it is the derivative of)."""

    name: str
    vr: int
    type: str
    causality: str
    variability: str = "continuous"
    start: object = None
    dims: tuple = ()
    copy_of: str | None = None
    derivative: str | None = None
    description: str = ""
    unit: str | None = None
    vr2: int | None = None  #: FMI 2 value reference when it differs (unique per type only)
    depends: tuple[str, ...] = ()  #: inputs this output depends on directly (besides copy_of)
    min: float | None = None  #: the declared minimum (a Float64 attribute)
    clocks: tuple[str, ...] = ()  #: the Clocks a clocked variable belongs to (FMI 3)
    #: a Clock's intervalVariability ('constant', 'countdown', 'triggered', ...)
    interval_variability: str | None = None
    interval: float | None = None  #: a Clock's intervalDecimal
    shift: float | None = None     #: a Clock's shiftDecimal
    priority: int | None = None    #: an input Clock's priority (0 is the highest)
    #: FMI 3 ``intermediateUpdate``: readable (outputs) in the intermediate-update callback
    intermediate: bool = False


@dataclass(frozen=True)
class ModelSpec:
    name: str
    description: str
    variables: list[Var]
    states: list[str] = field(default_factory=list)
    event_indicators: list[str] = field(default_factory=list)
    me: bool = False
    cs: bool = True
    time_vr: int = 0            #: value reference of the independent variable
    instantiation_token: str = ""
    #: more C sources (folders relative to fmus/ or absolute, each compiled and on the
    #: include path)
    c_dirs: tuple[str, ...] = ()
    #: the modelDescription's DefaultExperiment stepSize (None: no DefaultExperiment)
    default_step: float | None = None
    #: FMI 3 co-simulation with Event Mode and early return (hasEventMode,
    #: mightReturnEarlyFromDoStep); the model's model_step may return 4
    event_mode: bool = False
    #: FMI 3 scheduled execution (the model defines model_activate)
    se: bool = False
    #: FMI 3 co-simulation with intermediate update (providesIntermediateUpdate,
    #: canReturnEarlyAfterIntermediateUpdate): the model calls fmu_intermediate
    intermediate_update: bool = False
    #: the FMI versions the model is built for
    fmi_versions: tuple[int, ...] = (1, 2, 3)

    @property
    def token(self) -> str:
        return self.instantiation_token or "{hycosim-test-" + self.name + "-1}"


def _kind_default(t: str):
    return {"Boolean": False, "String": "", "Binary": b"\x00", "Float32": 0.0,
            "Float64": 0.0, "Enumeration": 0}.get(t, 0)


_PARAM_START = {"Float32": 0.25, "Float64": 1.5, "Int8": -7, "UInt8": 7, "Int16": -300,
                "UInt16": 300, "Int32": -70000, "UInt32": 70000, "Int64": -(2 ** 40),
                "UInt64": 2 ** 40, "Boolean": True, "String": "start", "Binary": b"\xca\xfe",
                "Enumeration": 5}


def _types() -> ModelSpec:
    """In FMI 2 the Integer, Boolean and String variables reuse the value references
    of the Real ones (unique per type only), so a lookup by number alone would mix
    them up."""
    vs = []
    real = 10 * (FMI3_TYPES.index("Float64") + 1)
    for k, t in enumerate(FMI3_TYPES):
        base = 10 * (k + 1)
        b2 = real if t in ("Int32", "Boolean", "String") else base
        disc = "continuous" if t in ("Float32", "Float64") else "discrete"
        vs += [Var(f"u_{t}", base + 1, t, "input", disc, _kind_default(t),
                   description=f"{t} input", vr2=b2 + 1),
               Var(f"y_{t}", base + 2, t, "output", disc, copy_of=f"u_{t}",
                   description=f"{t} output = u_{t}", vr2=b2 + 2),
               Var(f"p_{t}", base + 3, t, "parameter", "tunable", _PARAM_START[t],
                   description=f"tunable {t} parameter", vr2=b2 + 3),
               Var(f"q_{t}", base + 4, t, "output", disc, copy_of=f"p_{t}",
                   description=f"{t} output = p_{t}", vr2=b2 + 4)]
    vs += [Var("n", 200, "UInt64", "structuralParameter", "fixed", 3,
               description="size of ua and ya"),
           Var("ua", 201, "Float64", "input", "continuous", [0.0, 0.0, 0.0], dims=("n",),
               description="array input of size n"),
           Var("ya", 202, "Float64", "output", "continuous", dims=("n",), copy_of="ua",
               description="ya = ua"),
           Var("pa", 203, "Float64", "parameter", "fixed", [1.5, -2.5], dims=(2,),
               description="array parameter"),
           Var("qa", 204, "Float64", "output", "continuous", dims=(2,), copy_of="pa",
               description="qa = pa"),
           Var("ia", 205, "Int32", "input", "discrete", [0, 0], dims=(2,),
               description="integer array input"),
           Var("ja", 206, "Int32", "output", "discrete", dims=(2,), copy_of="ia",
               description="ja = ia")]
    return ModelSpec("types", "every variable type as input, output and parameter", vs)


def _stopper() -> ModelSpec:
    return ModelSpec("stopper", "a clock that asks to stop or fails on purpose", [
        Var("x", 1, "Float64", "output", description="time"),
        Var("steps", 2, "Int32", "output", "discrete", description="number of doSteps"),
        Var("stop_time", 3, "Float64", "parameter", "fixed", -1.0,
            description="the FMU asks to terminate here (< 0: never)"),
        Var("fail_time", 4, "Float64", "parameter", "fixed", -1.0,
            description="doStep returns an error status past this time (< 0: never)"),
        Var("discard_time", 5, "Float64", "parameter", "fixed", -1.0,
            description="doStep returns Discard past this time, without asking to stop")])


def _ball() -> ModelSpec:
    return ModelSpec("ball", "bouncing ball with a state event", [
        Var("h", 1, "Float64", "output", "continuous", 1.0, description="height (m)"),
        Var("der_h", 2, "Float64", "local", derivative="h"),
        Var("v", 3, "Float64", "output", "continuous", 0.0, description="velocity (m/s)"),
        Var("der_v", 4, "Float64", "local", derivative="v"),
        Var("g", 5, "Float64", "parameter", "fixed", 9.81, description="gravity (m/s2)"),
        Var("e", 6, "Float64", "parameter", "tunable", 0.7, description="restitution"),
        Var("v_min", 7, "Float64", "parameter", "fixed", 0.1,
            description="the ball rests below this bounce speed (m/s)"),
        Var("h_fixed", 8, "Float64", "parameter", "fixed", 1e-3,
            description="Euler step of the co-simulation (s)"),
        Var("bounces", 9, "Int32", "output", "discrete", description="number of impacts"),
        Var("resting", 10, "Boolean", "local", "discrete", False)],
        states=["h", "v"], event_indicators=["h"], me=True)


def _vdp() -> ModelSpec:
    return ModelSpec("vdp", "Van der Pol oscillator", [
        Var("x0", 1, "Float64", "output", "continuous", 2.0),
        Var("der_x0", 2, "Float64", "local", derivative="x0"),
        Var("x1", 3, "Float64", "output", "continuous", 0.0),
        Var("der_x1", 4, "Float64", "local", derivative="x1"),
        Var("mu", 5, "Float64", "parameter", "fixed", 1.0),
        Var("f", 7, "Float64", "input", "continuous", 0.0, description="forcing on x1'"),
        Var("h_fixed", 6, "Float64", "parameter", "fixed", 1e-3,
            description="Euler step of the co-simulation (s)")],
        states=["x0", "x1"], me=True)


def _timer() -> ModelSpec:
    return ModelSpec("timer", "a sawtooth reset by time events", [
        Var("x", 1, "Float64", "output", "continuous", 0.0, description="time since the tick"),
        Var("der_x", 2, "Float64", "local", derivative="x"),
        Var("period", 3, "Float64", "parameter", "fixed", 0.3, description="tick period (s)"),
        Var("ticks", 4, "Int32", "output", "discrete", description="number of ticks"),
        Var("stop_time", 5, "Float64", "parameter", "fixed", -1.0,
            description="a time event asks to terminate here (< 0: never)"),
        Var("next_tick", 6, "Float64", "local", "discrete", 0.0)],
        states=["x"], me=True, cs=False)


def _crane() -> ModelSpec:
    return ModelSpec("crane", "a mass on a spring, named as Modelica tools name variables", [
        Var("body.x", 1, "Float64", "output", "continuous", 0.5, unit="m",
            description="position"),
        Var("der(body.x)", 2, "Float64", "local", derivative="body.x"),
        Var("body.v", 3, "Float64", "output", "continuous", 0.0, unit="m/s",
            description="velocity"),
        Var("der(body.v)", 4, "Float64", "local", derivative="body.v"),
        Var("f.u[1]", 5, "Float64", "input", "continuous", 0.0, unit="N",
            description="actuator force"),
        Var("f.u[2]", 6, "Float64", "input", "continuous", 0.25, unit="N",
            description="disturbance force (start 0.25 N)"),
        Var("sensor.y[1]", 7, "Float64", "output", unit="m", depends=("f.u[1]",),
            description="body.x + feedthrough.D * f.u[1]"),
        Var("sensor.y[2]", 8, "Float64", "output", unit="m/s", description="body.v"),
        Var("spring.k", 9, "Float64", "parameter", "fixed", 4.0, description="N/m"),
        Var("damper.d", 10, "Float64", "parameter", "fixed", 0.5, description="N s/m"),
        Var("body.m", 11, "Float64", "parameter", "fixed", 1.0, unit="kg"),
        Var("feedthrough.D", 12, "Float64", "parameter", "fixed", 0.1,
            description="direct feedthrough of the force into sensor.y[1] (m/N)"),
        Var("'h fixed'", 13, "Float64", "parameter", "fixed", 1e-3,
            description="Euler step of the co-simulation (s)")],
        states=["body.x", "body.v"], default_step=1e-3)


def _ctrl() -> ModelSpec:
    return ModelSpec("ctrl", "a PD law with direct feedthrough", [
        Var("meas.y[1]", 1, "Float64", "input", "continuous", 0.0),
        Var("meas.y[2]", 2, "Float64", "input", "continuous", 0.0),
        Var("'ref.value'", 3, "Float64", "parameter", "tunable", 1.0),
        Var("gain.k[1]", 4, "Float64", "parameter", "fixed", 2.0),
        Var("gain.k[2]", 5, "Float64", "parameter", "fixed", 1.0),
        Var("act.f", 6, "Float64", "output", depends=("meas.y[1]", "meas.y[2]"),
            description="gain.k[1] ('ref.value' - meas.y[1]) - gain.k[2] meas.y[2]")])


def _mass() -> ModelSpec:
    return ModelSpec("mass", "mass 1 of a dual-mass oscillator, driven by the force F", [
        Var("x", 1, "Float64", "output", unit="m",
            description="position (calculated in initialisation)"),
        Var("der(x)", 2, "Float64", "local", derivative="x"),
        Var("v", 3, "Float64", "output", unit="m/s",
            description="velocity (calculated in initialisation)"),
        Var("der(v)", 4, "Float64", "local", derivative="v"),
        Var("a", 5, "Float64", "output", unit="m/s2", depends=("F",),
            description="acceleration (F - k x - d v) / m"),
        Var("F", 6, "Float64", "input", "continuous", 100.0, unit="N",
            description="force of the coupling on the mass (start 100 N)"),
        Var("m", 7, "Float64", "parameter", "fixed", 1.0, unit="kg"),
        Var("k", 8, "Float64", "parameter", "fixed", 10.0, description="wall spring (N/m)"),
        Var("d", 9, "Float64", "parameter", "fixed", 0.2, description="wall damper (N s/m)"),
        Var("x_start", 10, "Float64", "parameter", "fixed", 0.5, unit="m"),
        Var("v_start", 11, "Float64", "parameter", "fixed", 0.0, unit="m/s"),
        Var("steady", 12, "Float64", "parameter", "fixed", 0.0,
            description="1: start at rest at x = F / k (the connected force), 0: at x_start"),
        Var("h_fixed", 13, "Float64", "parameter", "fixed", 1e-4,
            description="Euler step of the co-simulation (s)"),
        Var("omega", 14, "Float64", "calculatedParameter", "fixed", unit="rad/s",
            description="natural frequency on the wall spring, sqrt(k / m)")],
        states=["x", "v"], me=True)


def _coupling() -> ModelSpec:
    return ModelSpec("coupling", "the spring-damper to mass 1 and mass 2 of a dual-mass "
                                 "oscillator", [
        Var("x1", 1, "Float64", "input", "continuous", 0.0, unit="m",
            description="position of mass 1 (start 0 m)"),
        Var("v1", 2, "Float64", "input", "continuous", 0.0, unit="m/s",
            description="velocity of mass 1"),
        Var("F", 3, "Float64", "output", unit="N", depends=("x1", "v1"),
            description="force on mass 1: c (x2 - x1) + dc (v2 - v1)"),
        Var("x2", 4, "Float64", "output", "continuous", 2.0, unit="m"),
        Var("der(x2)", 5, "Float64", "local", derivative="x2"),
        Var("v2", 6, "Float64", "output", "continuous", 0.0, unit="m/s"),
        Var("der(v2)", 7, "Float64", "local", derivative="v2"),
        Var("c", 8, "Float64", "parameter", "fixed", 5.0, description="coupling spring (N/m)"),
        Var("dc", 9, "Float64", "parameter", "fixed", 0.5,
            description="coupling damper (N s/m)"),
        Var("m2", 10, "Float64", "parameter", "fixed", 2.0, unit="kg"),
        Var("k2", 11, "Float64", "parameter", "fixed", 5.0, description="wall spring (N/m)"),
        Var("d2", 12, "Float64", "parameter", "fixed", 0.1, description="wall damper (N s/m)"),
        Var("h_fixed", 13, "Float64", "parameter", "fixed", 1e-4,
            description="Euler step of the co-simulation (s)")],
        states=["x2", "v2"], me=True)


def _quadrotor() -> ModelSpec:
    from hycosim.components.quadrotor.native import SOURCE_DIR

    vs = [Var(n, vr, "Float64", c, v, s, description=d, unit=u,
              min=1e-9 if n == "h_internal" else None)  # a zero sub-step never ends
          for n, vr, c, v, s, u, d in QUADROTOR_VARIABLES if c != "independent"]
    return ModelSpec("quadrotor", "hycosim D1 quadrotor plant, RK4 inside doStep", vs,
                     time_vr=999, instantiation_token=QUADROTOR_TOKEN,
                     c_dirs=(str(SOURCE_DIR),))


def _crasher() -> ModelSpec:
    q = _quadrotor()
    return ModelSpec("crasher", "the quadrotor plant, crashing on purpose past crash_time", [
        *q.variables,
        Var("crash_time", 300, "Float64", "parameter", "fixed", -1.0,
            description="the first doStep past this time crashes (< 0: never)"),
        Var("crash_mode", 301, "Float64", "parameter", "fixed", 1.0,
            description="1 segfault, 2 abort, 3 hang, 4 exit(3), 5 SIGKILL, 6 stack overflow")],
        time_vr=999, instantiation_token="{hycosim-crasher-1}", c_dirs=q.c_dirs)


def _bounce() -> ModelSpec:
    return ModelSpec("bounce", "bouncing ball, RK4 with located impacts, FMI 3 Event Mode", [
        Var("h", 1, "Float64", "output", "continuous", 1.0, unit="m", description="height",
            intermediate=True),
        Var("v", 2, "Float64", "output", "continuous", 0.0, unit="m/s",
            description="velocity", intermediate=True),
        Var("g", 3, "Float64", "parameter", "fixed", 9.81, unit="m/s2"),
        Var("e", 4, "Float64", "parameter", "fixed", 0.7, description="restitution"),
        Var("v_min", 5, "Float64", "parameter", "fixed", 0.1, unit="m/s",
            description="the ball rests below this bounce speed"),
        Var("h_int", 6, "Float64", "parameter", "fixed", 0.01, unit="s", min=1e-9,
            description="RK4 sub-step inside doStep"),
        Var("bounces", 7, "Int32", "output", "discrete", description="number of impacts"),
        Var("resting", 8, "Boolean", "local", "discrete", False),
        Var("updates", 9, "Int32", "local", "discrete", 0,
            description="intermediate-update callbacks the FMU made"),
        Var("returns", 10, "Int32", "local", "discrete", 0,
            description="early returns the importer requested and the FMU made")],
        event_mode=True, intermediate_update=True, fmi_versions=(3,))


def _stair() -> ModelSpec:
    return ModelSpec("stair", "a staircase of time events, FMI 3 Event Mode", [
        Var("y", 1, "Float64", "output", "discrete", description="steps * height"),
        Var("steps", 2, "Int32", "output", "discrete", description="number of steps taken"),
        Var("period", 3, "Float64", "parameter", "fixed", 0.3, unit="s", min=1e-9),
        Var("offset", 4, "Float64", "parameter", "fixed", 0.0, unit="s",
            description="the k-th step is at offset + k period"),
        Var("height", 5, "Float64", "parameter", "fixed", 1.0)],
        event_mode=True, fmi_versions=(3,))


def _clocks() -> ModelSpec:
    return ModelSpec("clocks", "periodic, countdown and triggered input Clocks, an output "
                               "Clock", [
        Var("periodic", 1, "Clock", "input", "discrete", interval_variability="constant",
            interval=0.25, shift=0.1, priority=0, description="every 0.25 s from 0.1 s"),
        Var("countdown", 2, "Clock", "input", "discrete", interval_variability="countdown",
            priority=1, description="its k-th interval is countdown_step * k"),
        Var("trigger", 3, "Clock", "input", "discrete", interval_variability="triggered",
            priority=2, description="ticked by the importer"),
        Var("out", 4, "Clock", "output", "discrete", interval_variability="triggered",
            depends=("periodic",), description="every out_every-th tick of periodic"),
        Var("u", 5, "Float64", "input", "discrete", 0.0, clocks=("trigger",),
            description="clocked by trigger"),
        Var("y", 6, "Float64", "output", "discrete", clocks=("out",), depends=("periodic",),
            description="clocked by out: the number of periodic ticks"),
        Var("n_periodic", 7, "Int32", "output", "discrete", depends=("periodic",)),
        Var("n_countdown", 8, "Int32", "output", "discrete", depends=("countdown",)),
        Var("n_trigger", 9, "Int32", "output", "discrete", depends=("trigger",)),
        Var("n_out", 10, "Int32", "output", "discrete", depends=("periodic",)),
        Var("last_u", 11, "Float64", "output", "discrete", depends=("trigger", "u"),
            description="u at the last tick of trigger"),
        Var("t_countdown", 12, "Float64", "output", "discrete", depends=("countdown",),
            description="the time of the last countdown tick"),
        Var("countdown_step", 13, "Float64", "parameter", "fixed", 0.3, unit="s", min=1e-9),
        Var("out_every", 14, "Int32", "parameter", "fixed", 4),
        Var("cd_changed", 15, "Boolean", "local", "discrete", False,
            description="a new countdown interval not yet reported"),
        Var("done", 16, "Int32", "local", "discrete", 0,
            description="the model partitions run in this instant (bits)"),
        Var("last", 17, "Int32", "output", "discrete",
            depends=("periodic", "countdown", "trigger"),
            description="the value reference of the input Clock whose partition ran last")],
        event_mode=True, se=True, fmi_versions=(3,))


MODELS: dict[str, ModelSpec] = {m.name: m for m in (_types(), _stopper(), _ball(), _vdp(),
                                                    _timer(), _crane(), _ctrl(), _mass(),
                                                    _coupling(), _quadrotor(), _crasher(),
                                                    _bounce(), _stair(), _clocks())}
