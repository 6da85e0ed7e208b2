"""The registry of controller architectures (design decision D30: register once).

An architecture is one module of :mod:`studies.controllers` that calls :func:`register`
with an :class:`Architecture`: its kind (``controller.kind``), its settings dataclass
(the scenario's ``[controller.<kind>]`` table, its keys declared with
:func:`studies.schema.key` like every scenario key), its factory of the attitude
controller block for both layouts, its search space for the study, its plot style and
how the builder wires it. The scenario check, ``hycosim run --controller``, the
builder, the study's plan, figures and claims and the controller FMU export
(``hycosim fmu export-controller --mode``, with each kind's ``mode_code``) read the
registry; nothing else lists the kinds.

Designs (a :class:`~components.control.mpc.LinearMPC`, a gain) are cached by
:func:`design` under a key made of the design function, the settings it is given and
the :class:`Model` (plant, step, bounds): the key is whatever the function can read,
so a new setting cannot be left out of it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Callable, Mapping

import numpy as np
from hycosim.automaton.exceptions import ParameterError, did_you_mean

from ..schema import Check

if TYPE_CHECKING:
    from hycosim.automaton import Block
    from hycosim.components.quadrotor.plant import QuadrotorParams

    from ..scenario import Scenario

__all__ = ["Architecture", "Context", "KINDS", "Knob", "Model", "architecture",
           "attitude_kinds", "design", "kinds", "moved_keys", "register", "registered", "space",
           "unregister"]


@dataclass(frozen=True)
class Knob:
    """One dimension of an architecture's search space.

    ``key`` is the scenario override (``controller.mpc.q_angle``); a number is searched in
    ``[low, high]`` (on a log scale with ``log``, whole numbers with ``integer``), a
    choice among ``choices``.
    """

    key: str
    low: float = 0.0
    high: float = 0.0
    log: bool = False
    integer: bool = False
    choices: tuple = ()

    def __post_init__(self):
        if self.choices:
            return
        if not self.low <= self.high or (self.log and self.low <= 0):
            raise ParameterError(f"knob `{self.key}` needs low <= high (and low > 0 on a log "
                                 f"scale); got low={self.low!r}, high={self.high!r}.")


@dataclass(frozen=True)
class Model:
    """What a design depends on beside its settings: the plant, the step, the torque-rate
    bound, offset-free prediction and the tube's disturbance bound W. Frozen and
    hashable: part of every design's cache key."""

    params: Any
    dt: float
    du_max: tuple[float, ...]
    offset_free: bool
    tube_noise_bound: tuple[float, ...]
    #: the MPC family's state bounds: the attitude error's magnitude per axis, then its
    #: rate's (0 = none; ``controller.angle_bound``, ``rate_bound``, issue 32)
    state_bound: tuple[float, ...] = (0.0,) * 6

    @classmethod
    def of(cls, sc: Scenario, params: QuadrotorParams) -> Model:
        c = sc.controller
        return cls(params, sc.dt, tuple(c.du_max), c.offset_free,
                   tuple(sc.disturbance.tube_noise_bound),
                   tuple(c.angle_bound) + tuple(c.rate_bound))

    def state_bounds(self) -> dict:
        """``x_min``/``x_max`` of the attitude error for the MPC family's designs, or {}
        without bounds (an entry of 0 is no bound on that entry)."""
        xb = np.array(self.state_bound, dtype=float)
        if not xb.any():
            return {}
        xb = np.where(xb > 0, xb, np.inf)
        return {"x_min": -xb, "x_max": xb}

    def error_model(self) -> tuple[np.ndarray, np.ndarray]:
        """The attitude error model's ``(A, B)`` (Assumption 1) at this step."""
        from hycosim.components.quadrotor.attitude import attitude_error_model

        return attitude_error_model(self.params.inertia, self.dt)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The torque and torque-rate bounds ``(tau, du)`` (N m, N m per step)."""
        from hycosim.components.quadrotor.plant import torque_bounds

        return torque_bounds(self.params), np.array(self.du_max, dtype=float)


_DESIGNS: dict[tuple, Any] = {}


def design(fn: Callable[[Any, Model], Any], settings, model: Model):
    """``fn(settings, model)``, cached: identical agents (and a sweep worker's runs)
    share one design; the blocks keep the per-agent state and start every run cold."""
    key = (fn.__module__, fn.__qualname__, settings, model)
    if key not in _DESIGNS:
        _DESIGNS[key] = fn(settings, model)
    return _DESIGNS[key]


@dataclass(frozen=True, eq=False)
class Context:
    """What a factory gets: the scenario, the plant's parameters and the noise seeds of
    the agents it serves (the random switching law draws from them).

    A fleet of tuning groups (many tunings of one architecture in one run) also has
    ``tunings``: one context per group, in the order of the fleet's agents, each with
    its own scenario (the same but for the controller's tables) and the seeds of its
    agents. A factory of an architecture registered with ``groups=True`` then makes one
    block whose group ``g`` serves ``len(tunings[g].seeds)`` agents as ``tunings[g]``'s
    own block would (:attr:`group_sizes`)."""

    sc: Scenario
    params: QuadrotorParams
    seeds: tuple[int, ...] = ()
    tunings: tuple[Context, ...] = ()

    @property
    def group_sizes(self) -> list[int] | None:
        """The agents of each tuning group (None without groups)."""
        return [len(c.seeds) for c in self.tunings] if self.tunings else None

    def each(self) -> tuple[Context, ...]:
        """The contexts of the tuning groups, or this one alone."""
        return self.tunings or (self,)

    @property
    def model(self) -> Model:
        return Model.of(self.sc, self.params)

    def settings(self, kind: str) -> Any:
        """The ``[controller.<kind>]`` table of the scenario."""
        return self.sc.controller[kind]

    def design(self, fn: Callable[[Any, Model], Any], kind: str):
        """``fn`` applied to the ``[controller.<kind>]`` table (cached, :func:`design`)."""
        return design(fn, self.settings(kind), self.model)


#: A factory: ``(context, block name, instances) -> the attitude controller block``;
#: ``instances`` is the fleet's number of agents (fleet layout: (N, k) ports) or None
#: (one agent's block with vector ports).
Factory = Callable[[Context, str, "int | None"], "Block"]


@dataclass(frozen=True)
class Architecture:
    """A controller architecture as the registry holds it.

    Parameters
    ----------
    kind : str
        Its ``controller.kind`` and the name of its table ``[controller.<kind>]``.
    settings : type
        A frozen dataclass whose fields are :func:`studies.schema.key` s; it may define
        ``check(self, key)`` for rules across its fields (``key``: the table's dotted
        name, for the message).
    factory : callable
        :data:`Factory`.
    label, doc : str
        The study's name for it and a one-line description (``controller.kind``'s doc).
    style : (colour, marker)
        Its matplotlib colour and marker on the study's figures.
    space : tuple of Knob
        Its search space for the study.
    uses : tuple of str
        The other tables its designs read (the hybrid: ``mpc``, ``tube``).
    legacy : dict
        Keys of the old flat ``[controller]`` table that moved into this table: old name
        -> field name (read with a deprecation warning).
    outer : {'consensus', 'position-pid'}
        The outer loop: the consensus law, or the cascade's own position PID per slot.
    feedback : {'error', 'attitude'}
        What the block reads: the attitude error ``xi`` on port ``x``, or
        ``attitude_ref`` and the plant's ``state``.
    command : str
        Its torque output port.
    rate_bound : bool
        Whether its command respects the torque-rate bound ``controller.du_max``.
    switched : bool
        It switches between controllers (the study's switched family).
    classical : bool
        A PID-family controller (no model, no optimiser): the study's C7 compares the
        hybrid with each.
    tube : callable, optional
        ``context -> TubeMPC`` of the tube whose set a run reports (hybrid, tube).
    mode_code : int, optional
        The code the exported attitude controller (``hycosim fmu export-controller``,
        :mod:`studies.controller_fmu`) reports on its integer output ``mode`` while this
        controller acts: a non-negative int no other registered kind uses, required of
        every kind that can run as the attitude loop (:attr:`attitude_loop`) unless it
        switches. A switched architecture leaves it None: its modes are named by the
        kinds it ``uses``, in upper case (the hybrid's ``MPC`` and ``TUBE``), and it
        reports the code of the one active at each step.
    groups : bool
        Its factory serves tuning groups (:attr:`Context.tunings`): a sweep may then run
        many of its tunings as one fleet (:func:`studies.simulation.simulate_tunings`).
    group_by : tuple of str
        The fields of its settings that tuning groups of one fleet must share (they shape
        its block, e.g. the hybrid's switching law).
    """

    kind: str
    settings: type
    factory: Factory
    label: str
    doc: str
    style: tuple[str, str]
    space: tuple[Knob, ...] = ()
    uses: tuple[str, ...] = ()
    legacy: Mapping[str, str] = field(default_factory=dict)
    outer: str = "consensus"
    feedback: str = "error"
    command: str = "u"
    rate_bound: bool = True
    switched: bool = False
    classical: bool = False
    tube: Callable[[Context], Any] | None = None
    mode_code: int | None = None
    groups: bool = False
    group_by: tuple[str, ...] = ()

    @property
    def attitude_loop(self) -> bool:
        """Whether it can run alone as one agent's attitude loop (and so be exported as
        the controller FMU): it reads the attitude error ``xi`` and leaves the outer loop
        to the consensus law."""
        return self.feedback == "error" and self.outer == "consensus"

    def __post_init__(self):
        if not dataclasses.is_dataclass(self.settings):
            raise ParameterError(f"architecture {self.kind!r}: `settings` must be a dataclass; "
                                 f"got {self.settings!r}.")
        for name, allowed in (("outer", ("consensus", "position-pid")),
                              ("feedback", ("error", "attitude"))):
            if getattr(self, name) not in allowed:
                raise ParameterError(f"architecture {self.kind!r}: `{name}` must be one of "
                                     f"{allowed}; got {getattr(self, name)!r}.")
        fields = {f.name for f in dataclasses.fields(self.settings)}
        bad = [f for f in self.legacy.values() if f not in fields]
        if bad:
            raise ParameterError(f"architecture {self.kind!r}: `legacy` names fields its "
                                 f"settings lack: {bad}.")
        code = self.mode_code
        if code is not None and (isinstance(code, bool) or not isinstance(code, int)
                                 or code < 0):
            raise ParameterError(f"architecture {self.kind!r}: `mode_code` must be a "
                                 f"non-negative int or None; got {code!r}.")
        if code is not None and self.switched:
            raise ParameterError(f"architecture {self.kind!r} switches: it reports the code "
                                 f"of its active mode's controller, so `mode_code` must be "
                                 f"None; got {code!r}.")


_REGISTRY: dict[str, Architecture] = {}


def register(arch: Architecture) -> Architecture:
    """Add ``arch`` to the registry (a kind registers once)."""
    if not isinstance(arch, Architecture):
        raise ParameterError(f"`register` takes an Architecture; got {arch!r}.")
    if arch.kind in _REGISTRY:
        raise ParameterError(f"controller kind {arch.kind!r} is already registered.")
    missing = [u for u in arch.uses if u not in _REGISTRY]
    if missing:
        raise ParameterError(f"architecture {arch.kind!r} uses the tables of {missing}, "
                             f"which are not registered (register them first).")
    if arch.attitude_loop and not arch.switched and arch.mode_code is None:
        raise ParameterError(f"architecture {arch.kind!r} reads the error `xi` under the "
                             f"consensus law, so it exports as the attitude controller FMU: "
                             f"it needs a `mode_code` (the FMU's `mode` output; taken: "
                             f"{_codes()}); got None.")
    taken = {c: k for k, c in _codes().items()}
    if arch.mode_code is not None and arch.mode_code in taken:
        raise ParameterError(f"architecture {arch.kind!r}: `mode_code` {arch.mode_code} is "
                             f"{taken[arch.mode_code]!r}'s (taken: {_codes()}).")
    _REGISTRY[arch.kind] = arch
    return arch


def unregister(kind: str) -> None:
    """Remove ``kind`` (a test's scratch architecture)."""
    if kind not in _REGISTRY:
        raise ParameterError(f"controller kind {kind!r} is not registered.")
    users = [a.kind for a in _REGISTRY.values() if kind in a.uses]
    if users:
        raise ParameterError(f"controller kind {kind!r} is used by {users}.")
    del _REGISTRY[kind]


def kinds() -> tuple[str, ...]:
    """The registered kinds, in registration order."""
    return tuple(_REGISTRY)


def registered() -> tuple[Architecture, ...]:
    return tuple(_REGISTRY.values())


def attitude_kinds() -> tuple[str, ...]:
    """The kinds that can run alone as one agent's attitude loop
    (:attr:`Architecture.attitude_loop`), in registration order: the controllers
    ``hycosim fmu export-controller --mode`` exports."""
    return tuple(a.kind for a in _REGISTRY.values() if a.attitude_loop)


def _codes() -> dict[str, int]:
    """The registered kinds' ``mode_code`` s (kind -> code)."""
    return {a.kind: a.mode_code for a in _REGISTRY.values() if a.mode_code is not None}


def architecture(kind: str) -> Architecture:
    """The architecture of ``kind``."""
    try:
        return _REGISTRY[kind]
    except KeyError:
        raise ParameterError(f"`controller.kind` must be one of {kinds()}; got {kind!r}"
                             f"{did_you_mean(str(kind), kinds())}.") from None


def space(kind: str) -> tuple[Knob, ...]:
    """The search space of ``kind``: its own knobs, after those of the tables it uses when
    it switches between their controllers (the hybrid's two modes are searched jointly
    with its guard); a PID that reads the tube's gains only for its ``tube`` tuning keeps
    its own knobs, since its searched ``omega`` replaces those gains."""
    arch = architecture(kind)
    out: list[Knob] = []
    for k in (*(arch.uses if arch.switched else ()), kind):
        out += [kn for kn in architecture(k).space if kn not in out]
    return tuple(out)


def moved_keys() -> dict[str, list[str]]:
    """Old flat ``[controller]`` keys -> the ``kind.field`` s they moved to."""
    out: dict[str, list[str]] = {}
    for a in _REGISTRY.values():
        for old, new in a.legacy.items():
            out.setdefault(old, []).append(f"{a.kind}.{new}")
    return out


class _Kinds(Check):
    """``controller.kind``'s rule: one of the kinds registered when it is checked."""

    __slots__ = ()

    def __init__(self):
        pass

    @property  # type: ignore[override]  # (a read-only view of the registry, not a slot)
    def phrase(self) -> str:
        return f"be one of {kinds()}"

    @property  # type: ignore[override]
    def allowed(self) -> tuple:
        return kinds()

    @property  # type: ignore[override]
    def test(self) -> Callable[[Any], bool]:
        return lambda v: v in _REGISTRY


#: ``controller.kind``'s rule (the registered kinds).
KINDS: Check = _Kinds()
