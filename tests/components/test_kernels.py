"""Every registered accelerated kernel against its numpy reference, and the seam.

The twin harness iterates :func:`hycosim.components.registered` (so a new kernel
cannot be left out: a kernel without a case here fails
``test_every_registered_kernel_has_a_twin_case``): for each kernel, hypothesis draws
the size (one instance, vector ports, a few), the inputs (ranges that make the paths
branch: saturation, tilt limits, bounds that bind, faults, switches) and whether one
input entry is NaN at one step; the block is built twice, with that kernel alone
switched off (``HYCOSIM_KERNEL_OFF``, its numpy reference) and on, and every output
and state must agree to 1e-12 (NaN where the reference has NaN), or both raise the
same error. Below it: the seam's own checks (named, typed arguments) and the
block-level tests of the paths' branches.
"""

from __future__ import annotations

import ctypes
import os
import shutil

import numpy as np
import pytest
from hycosim.automaton import Block, Diagram, Master
from hycosim.automaton.exceptions import KernelError, ParameterError, SimulationError, ZenoError
from hycosim.automaton.family import FAMILY, HybridFamily, InfNormGuard
from hycosim.automaton.hybrid import Edge
from hycosim.automaton.native import Buffers, Frozen, Signature, Twin, choose, header
from hycosim.components import registered
from hycosim.components.control.blocks import ControllerBlock, MPCController, TubeController
from hycosim.components.control.mpc import LinearMPC
from hycosim.components.control.tube import TubeMPC
from hycosim.components.formation.consensus import ConsensusLaw
from hycosim.components.formation.graph import build_topology
from hycosim.components.quadrotor import mixer as mixer_module
from hycosim.components.quadrotor.attitude import (
    AttitudeError,
    attitude_error_model,
    attitude_switch,
)
from hycosim.components.quadrotor.mixer import Mixer, RotorFault
from hycosim.components.quadrotor.plant import QuadrotorFleet
from hycosim.components.quadrotor.position import PositionLayer
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.helpers import ROOT

TOL = 1e-12

_CC = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")  # as the build
pytestmark = pytest.mark.skipif(_CC is None or shutil.which(_CC) is None,
                                reason="no C compiler for the kernels")



def _off(name: str | None, make):
    """``make()`` with kernel ``name`` alone switched off (None: all on)."""
    old = os.environ.pop("HYCOSIM_KERNEL_OFF", None)
    if name is not None:
        os.environ["HYCOSIM_KERNEL_OFF"] = name
    try:
        return make()
    finally:
        os.environ.pop("HYCOSIM_KERNEL_OFF", None)
        if old is not None:
            os.environ["HYCOSIM_KERNEL_OFF"] = old


def _same(x, ref, what: str) -> None:
    x, ref = np.asarray(x, float), np.asarray(ref, float)
    assert x.shape == ref.shape, what
    np.testing.assert_array_equal(np.isnan(x), np.isnan(ref), err_msg=what)
    ok = ~np.isnan(ref)
    np.testing.assert_allclose(x[ok], ref[ok], rtol=0, atol=TOL * max(1.0, np.abs(ref[ok]).max()
                               if ok.any() else 1.0), err_msg=what)


def _run_twins(name: str, make, inputs, steps: int, after=None, h: float = 0.01) -> None:
    """Drive the twins (kernel ``name`` on, and off alone) with the same ``inputs(k)``;
    every output (and ``after(block)``) agrees, or both raise the same error."""
    on, ref = _off(None, make), _off(name, make)
    for b in (on, ref):
        b.initialize(0.0)
    for k in range(steps):
        u = inputs(k)
        errors = []
        for b in (on, ref):
            for p, v in u.items():
                b.u[p] = np.array(v, dtype=float)
            try:
                b.output(k * h)
                errors.append(None)
            except Exception as exc:  # noqa: BLE001 - compared below
                errors.append(f"{type(exc).__name__}: {exc}")
        assert errors[0] == errors[1], f"step {k}: {errors}"
        if errors[0] is not None:
            return
        for p in ref.y:
            _same(on.y[p], ref.y[p], f"{name}: output {p!r} at step {k}")
        if after is not None:
            _same(after(on), after(ref), f"{name}: state at step {k}")
        errors = []
        for b in (on, ref):
            try:
                b.do_step(k * h, h)
                errors.append(None)
            except Exception as exc:  # noqa: BLE001
                errors.append(f"{type(exc).__name__}: {exc}")
        assert errors[0] == errors[1], f"step {k}: {errors}"
        if errors[0] is not None:
            return


def _twin_designs():
    A, B = attitude_error_model([0.0075, 0.0075, 0.013], 0.01)
    kw = dict(Np=6, Nc=3, Q=np.diag([100.0] * 3 + [1.0] * 3), R=0.1 * np.eye(3),
              u_min=np.full(3, -0.08), u_max=np.full(3, 0.08), du_min=np.full(3, -0.01),
              du_max=np.full(3, 0.01), dt=0.01)
    return LinearMPC(A, B, **kw), TubeMPC(A, B, **kw, w_bar=np.full(6, 1e-5))


_MPC, _TUBE = None, None


def _mpc_tube():
    global _MPC, _TUBE
    if _MPC is None:
        _MPC, _TUBE = _twin_designs()
    return _MPC, _TUBE


def _state(rng, N):
    x = rng.normal(0, 0.5, (N, 12))
    x[:, 8] = rng.uniform(-3 * np.pi, 3 * np.pi, N)  # yaw wraps both ways
    return x


def _case(name: str, rng, N: int, batched: bool, nan_at: int | None):
    """(make, inputs, steps, after) of kernel ``name``'s twin case."""
    inst = N if batched else None
    N = N if batched else 1

    def shape(k):
        return (N, k) if batched else (k,)

    def poison(k, u):  # one NaN entry of the first input, at step nan_at
        if k == nan_at:
            first = next(iter(u))
            u[first] = np.array(u[first], dtype=float)
            u[first].reshape(-1)[rng.integers(u[first].size)] = np.nan
        return u

    if name == "position":
        return (lambda: PositionLayer("l", instances=inst, observer_bandwidth=5.0),
                lambda k: poison(k, {"accel": rng.normal(0, 6.0, shape(3)),
                                     "state": _state(rng, N).reshape(shape(12)),
                                     "psi_ref": np.array([rng.uniform(-1, 1)])}),
                8, lambda b: b.d_hat)
    if name == "attitude_error":
        return (lambda: AttitudeError("e", 0.01, instances=inst),
                lambda k: poison(k, {"state": _state(rng, N).reshape(shape(12)),
                                     "attitude_ref": rng.normal(0, 1.0, shape(3))}), 6, None)
    if name == "consensus":
        n = max(N, 3)
        topo = build_topology("ring" if n > 3 else "complete", n, [0], 1.0)
        offs = rng.normal(0, 1, (n, 3))
        # the compiled law always goes through neighbour lists: its reference is the numpy
        # law through them too (dense G @ e would spread a NaN through zero weights)
        return (lambda: ConsensusLaw("law", topo, 1.5, 2.5, offs, estimator_gain=20.0,
                                     array_ports=True, sparse=True),
                lambda k: poison(k, {"state": _state(rng, n), "reference": rng.normal(0, 1, 9)}),
                8, lambda b: b.a_hat)
    if name == "mixer":
        faults = {0: [RotorFault(1, 0.6, 0.02)]}
        if N > 2:
            faults[2] = [RotorFault(3, 0.0, 0.03)]
        lag = 0.02 if rng.random() < 0.5 else None
        return (lambda: Mixer("mix", faults=faults if batched else faults[0], motor_tau=lag,
                              instances=inst),
                lambda k: poison(k, {"f_t": rng.uniform(-5, 45, shape(1)),
                                     "torque": rng.normal(0, 0.5, shape(3))}), 8, None)
    if name == "plant":
        x0 = rng.normal(0, 0.3, (N, 12))
        return (lambda: QuadrotorFleet("p", N, x0=x0, substeps=2, array_ports=True),
                lambda k: poison(k, {"f_t": rng.uniform(10, 30, (N, 1)),
                                     "torque": rng.normal(0, 0.2, (N, 3)),
                                     "noise": rng.normal(0, 0.5, (N, 3)),
                                     "disturbance": rng.normal(0, 0.5, (N, 3))}),
                6, lambda b: b.x)
    mpc, tube = _mpc_tube()
    if name in ("mpc", "qp"):
        big = 100.0 if name == "mpc" else 300.0  # qp: most rows need the QP
        return (lambda: MPCController("m", mpc, instances=inst, period=0.01),
                lambda k: poison(k, {"x": (rng.normal(0, 2e-4, (N, 6)) * np.where(
                    rng.random((N, 1)) < 0.4, big, 1.0)).reshape(shape(6))}),
                8, lambda b: np.hstack([b.plans, b.active]))
    if name == "tube":
        return (lambda: TubeController("t", tube, instances=inst, period=0.01),
                lambda k: poison(k, {"x": (rng.normal(0, 0.02, (N, 6)) * np.where(
                    rng.random((N, 1)) < 0.3, 30.0, 1.0)).reshape(shape(6))}),
                8, lambda b: np.hstack([b.z, b.v, b.plans, b.projected[:, None]]))
    raise KeyError(name)


class _Guards(Block):  # guard signals crossing zero fast and slowly, some NaN
    def __init__(self, name, N, nan_at):
        super().__init__(name, outputs={"g": (N, 2)})
        self.N, self.nan_at = N, nan_at

    def output(self, t):
        g = np.sin(np.geomspace(40.0, 2.0, self.N)[:, None] * t + np.arange(2 * self.N).reshape(
            self.N, 2))
        if self.nan_at is not None and abs(t - 0.01 * self.nan_at) < 1e-9:
            g[0, 0] = np.nan
        self.y["g"] = g


def _family_twins(N: int, nan_at: int | None, dwell: float) -> None:
    """The family round: both runs give the same modes and jumps, or the same error."""
    edges = [Edge("A", "B", InfNormGuard("g", (0, 2), 0.5), +1, hysteresis=0.1),
             Edge("B", "A", lambda t, x, u: u["g"][:, 1], -1, dwell=dwell),
             Edge("B", "C", None, dwell=0.2, priority=1),
             Edge("C", "A", lambda t, x, u: u["g"][:, 0], +1)]
    runs = []
    for off in (None, "family"):
        def make():
            d = Diagram([_Guards("src", N, nan_at),
                         HybridFamily("fam", N, ["A", "B", "C"], edges, "A",
                                      inputs={"g": (N, 2)}, feedthrough=True)])
            d.connect("src.g", "fam.g")
            return d
        try:
            tr = Master(_off(off, make), 0.01).run(0.8)
            runs.append((tr.modes["fam"].tolist(), [(j.t, j.instance, j.edge, j.guard)
                                                     for j in tr.jumps]))
        except SimulationError as exc:
            runs.append(str(exc))
    assert runs[0] == runs[1]


class _Out(Block):
    """A block whose output ``y`` is whatever the test sets."""

    def __init__(self, shape):
        super().__init__("b", outputs={"y": shape})


def _check_twins(rng, N: int, batched: bool, nan_at: int | None) -> None:
    """The output check: compiled and numpy accept the same values and name the same
    first bad one (NaN, inf, another shape, a strided view, ints, a list)."""
    from hycosim.automaton.master import _OutputCheck

    shape = (N, 3) if batched else (N,)
    values = [rng.normal(size=shape), np.ones(shape, dtype=int), rng.normal(size=shape).tolist(),
              np.repeat(rng.normal(size=shape), 2, axis=-1)[..., ::2], np.ones((N + 1, 2))]
    if nan_at is not None:
        bad = rng.normal(size=shape)
        bad.reshape(-1)[nan_at % bad.size] = [np.nan, np.inf, -np.inf][nan_at % 3]
        values.append(bad)
    for value in values:
        errors = []
        for off in (None, "check"):
            b = _Out(shape)
            check = _off(off, lambda b=b: _OutputCheck([b]))
            assert (check._call is not None) == (off is None)
            b.y["y"] = value
            try:
                check(0.5, 3)
                errors.append(None)
            except SimulationError as exc:
                errors.append(str(exc))
        assert errors[0] == errors[1], errors


def _ours() -> dict:
    """The registered kernels of hycosim's own blocks (a tutorial or a user registers its
    own into the same registry when it runs in this process: not ours to check here)."""
    return {k: v for k, v in registered().items()
            if v.reference.startswith("hycosim.")}


def test_every_registered_kernel_has_a_twin_case():
    reg = _ours()
    cases = {"position", "attitude_error", "consensus", "mixer", "plant", "mpc", "qp", "tube",
             "family", "check"}
    assert set(reg) == cases, f"kernels without a twin case: {set(reg) - cases}"
    for name, entry in reg.items():
        assert entry.name == name and entry.entries and entry.reference


@pytest.mark.parametrize("name", sorted(registered()))
@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2 ** 32 - 1), N=st.integers(1, 7), batched=st.booleans(),
       nan_at=st.one_of(st.none(), st.integers(0, 5)))
def test_each_registered_kernel_equals_its_numpy_reference(name, seed, N, batched, nan_at):
    if name == "family":
        return _family_twins(N, nan_at, dwell=0.05 * (seed % 3))
    if name == "check":
        return _check_twins(np.random.default_rng(seed), N, batched, nan_at)
    make, inputs, steps, after = _case(name, np.random.default_rng(seed), N, batched, nan_at)
    _run_twins(name, make, inputs, steps, after)


def test_a_switch_mixes_a_compiled_and_a_numpy_controller(monkeypatch):
    """The tube's kernel off alone: the switch runs the MPC compiled, the tube in numpy,
    and gives what the all-numpy switch gives."""
    mpc, tube = _mpc_tube()
    monkeypatch.setenv("HYCOSIM_KERNEL_OFF", "tube")
    mixed = attitude_switch("s", mpc, tube, 0.01, eps=0.02, instances=6)
    assert [type(srv[0]).__name__ for srv in mixed._servers] == ["partial", "_Reference"]
    ref = attitude_switch("s", mpc, tube, 0.01, eps=0.02, instances=6, kernel="numpy")
    rng = np.random.default_rng(9)
    _drive((mixed, ref), lambda k: {"x": rng.normal(0, 0.02, (6, 6))}, 60,
           after=lambda b: b.mode_index.astype(float))
    assert len(ref.jumps) > 5


def test_a_kernel_switched_off_alone_leaves_the_others_on(monkeypatch):
    monkeypatch.setenv("HYCOSIM_KERNEL_OFF", "mixer, position")
    assert type(Mixer("m", instances=2)._k).__name__ == "MixerKernel"
    assert type(PositionLayer("l", instances=2)._k).__name__ == "PositionKernel"
    assert type(AttitudeError("e", 0.01, instances=2)._k).__name__ == "ErrorTwin"
    # an explicit 'c' is not overridden by the switch
    assert type(Mixer("m", instances=2, kernel="c")._k).__name__ == "MixerTwin"


def test_controllers_call_one_kernel_object_whose_twin_reads_the_design_accessors(monkeypatch):
    """The MPC and tube blocks serve through their kernel object: the numpy reference
    with the kernel off, the compiled twin (its buffers its own) otherwise; the twin
    reads the design through ``kernel_arrays``, the design's own arrays."""
    mpc, tube = _mpc_tube()
    monkeypatch.setenv("HYCOSIM_KERNEL_OFF", "tube")
    m = MPCController("m", mpc, instances=3, period=0.01)
    t = TubeController("t", tube, instances=3, period=0.01)
    assert (type(m._k).__name__, type(t._k).__name__) == ("MPCTwin", "TubeKernel")
    assert m._k.reference.block is m and not hasattr(m, "_cb")
    assert m._k._b.plans is m.plans and m._k._b.act is m.active  # the state by address
    assert type(m.serve(None, 0, [np.zeros((3, mpc.m))])[0]).__name__ == "partial"
    assert type(t.serve(None, 0, [np.zeros((3, tube.m))])[0]).__name__ == "_Reference"
    k, kt = mpc.kernel_arrays, tube.kernel_arrays
    assert k.WT is mpc.kernel_arrays.WT and k.nv == 2 * mpc.Nc * mpc.m
    assert k.WT.shape == (mpc.nz, k.nv) and k.M.shape == (k.nv, k.nv)
    np.testing.assert_array_equal(kt.KT, tube.K.T)
    np.testing.assert_array_equal(kt.AT, tube.A.T)
    np.testing.assert_array_equal(kt.BT, tube.B.T)


def test_arguments_are_named_typed_and_checked():
    sig = Signature("k_demo", "int n; double a; const double *x; double *y; const int8_t *m?")
    assert "struct k_demo_args {\n    int n;\n    double a;\n    const double *x;" in \
        sig.c_declaration()
    assert "int k_demo(const struct k_demo_args *a);" in header([sig], "G")
    lib = mixer_module.LIBRARY.load()
    mix = mixer_module.LIBRARY["k_mixer_output"]
    good = dict(N=2, f_t=np.zeros(2), tau=np.zeros((2, 3)), UT=np.eye(4), MT=np.eye(4),
                t_max=1.0, eta=None, lag=None, T=np.zeros((2, 4)), w=np.zeros((2, 4)),
                sat=np.zeros((2, 1)))
    assert mix.bind(lib, **good)() == 0
    with pytest.raises(ParameterError, match=r"kernel 'k_mixer_output' has no argument 'tmax'"
                                             r".*did you mean 't_max'"):
        mix.bind(lib, **{**good, "tmax": 1.0})
    with pytest.raises(ParameterError, match=r"argument 'sat' is not given"):
        mix.bind(lib, **{k: v for k, v in good.items() if k != "sat"})
    with pytest.raises(ParameterError, match=r"argument 'tau' \(const double \*\) must be a "
                                             r"float64 array; got int64"):
        mix.bind(lib, **{**good, "tau": np.zeros((2, 3), dtype=np.int64)})
    with pytest.raises(ParameterError, match=r"argument 'T' must be C-contiguous; got strides"):
        mix.bind(lib, **{**good, "T": np.zeros((2, 8))[:, ::2]})
    with pytest.raises(ParameterError, match=r"argument 'f_t' \(const double \*\) may not be "
                                             r"NULL"):
        mix.bind(lib, **{**good, "f_t": None})
    ro = np.zeros((2, 4))
    ro.flags.writeable = False
    with pytest.raises(ParameterError, match=r"argument 'w' \(double \*\) is written by the "
                                             r"kernel; got a read-only array"):
        mix.bind(lib, **{**good, "w": ro})
    call = mix.bind(lib, **good)
    with pytest.raises(AttributeError):
        call.args.tmax = 2.0  # a misspelt scalar is refused, not added
    with pytest.raises(TypeError):
        call.args.N = 2.5
    other = Signature("k_mixer_output", "int N")  # another struct for the same entry point
    with pytest.raises(ctypes.ArgumentError):
        mix.entry_point(lib)(ctypes.byref(other.struct()))
    with pytest.raises(ParameterError, match=r"cannot declare 'float \*x'"):
        Signature("k_bad", "float *x")


def test_parameters_copied_into_a_kernel_are_fixed():
    law = PositionLayer("l", instances=2)
    with pytest.raises(ParameterError, match=r"`max_tilt` of PositionLayer 'l' is fixed when "
                                             r"the block is built"):
        law.max_tilt = 0.1
    with pytest.raises(ParameterError, match=r"`k1` of ConsensusLaw 'c' is fixed"):
        ConsensusLaw("c", build_topology("ring", 4, [0], 1.0), 1.0, 2.0).k1 = 3.0
    with pytest.raises(ParameterError, match=r"`motor_tau` of Mixer 'm' is fixed"):
        Mixer("m", instances=2).motor_tau = 0.1
    mpc, _ = _mpc_tube()
    with pytest.raises(ParameterError, match=r"`mpc` of MPCController 'm' is fixed"):
        MPCController("m", mpc, instances=2, period=0.01).mpc = mpc
    assert isinstance(PositionLayer.__dict__["max_tilt"], Frozen)


def test_the_kernels_build_where_there_is_a_compiler():
    libraries = {acc.library.stem: acc.library for acc in _ours().values()}
    assert FAMILY.stem in libraries and len(libraries) >= 8
    assert all(lib.load() is not None for lib in libraries.values())


def test_every_call_checks_its_return_code():
    # the one call point: a code below the signature's results is the kernel refusing
    # its sizes (past its stack buffers), raised, never read as a result
    from hycosim.components.control.compiled import LIBRARY, mpc_select

    lib = LIBRARY.load()
    n, m, nz = 2, 1, 300  # z longer than the kernel's 256 entries
    b = Buffers(X=(1, n), U_prev=(1, m), extra=(1, nz - n - m), plans=(1, 2), Z=(1, nz),
                counts=np.zeros((1, 3), np.int64), rej=np.zeros(1, np.int64))
    call = mpc_select(lib, b, None, 0, np.zeros((1, m)), n=n, m=m, WT=np.zeros((nz, 4)),
                      centre=np.zeros(4), half=np.ones(4), nd=2)
    with pytest.raises(KernelError, match=r"kernel 'k_mpc_select' refused its arguments \(it "
                                          r"returned -1; its results are >= 0\)"):
        call()
    # -1 is a result of the family round (a NaN guard): not refused there
    assert FAMILY["k_family_round"].lowest == -1 and LIBRARY["k_mpc_select"].lowest == 0


def _compiled(b) -> bool:
    k = getattr(b, "_k", None)
    return isinstance(k, Twin) if k is not None else b._lib is not None


def _twins(make):
    c, n = make("c"), make("numpy")
    assert _compiled(c) and not _compiled(n)
    return c, n


def _drive(blocks, inputs, steps: int, h: float = 0.01, after=None):
    """Feed both blocks the inputs ``inputs(k)`` for ``steps`` steps; compare every
    output (and ``after(block)`` if given) at each step."""
    for b in blocks:
        b.initialize(0.0)
    for k in range(steps):
        t = k * h
        u = inputs(k)
        for b in blocks:
            for p, v in u.items():
                b.u[p] = v.copy()
            b.output(t)
        c, n = blocks
        for p in n.y:
            np.testing.assert_allclose(c.y[p], n.y[p], rtol=0, atol=TOL, err_msg=f"{p} @ {k}")
        if after is not None:
            np.testing.assert_allclose(after(c), after(n), rtol=0, atol=TOL)
        for b in blocks:
            b.do_step(t, h)


def test_position_layer_with_limits_and_observer():
    rng = np.random.default_rng(1)
    N = 7
    c, n = _twins(lambda k: PositionLayer("l", instances=N, observer_bandwidth=5.0, kernel=k))

    def inputs(k):
        X = rng.normal(0, 0.3, (N, 12))
        X[:, 8] = rng.uniform(-np.pi, np.pi, N)
        # large horizontal demands hit the tilt limit, low vertical ones the thrust floor
        return {"accel": rng.normal(0, 6.0, (N, 3)), "state": X,
                "psi_ref": np.array([rng.uniform(-1, 1)])}

    _drive((c, n), inputs, 60, after=lambda b: b.d_hat)
    assert np.abs(n.d_hat).max() > 0.1  # the observer did move


def test_fleet_plant_series_and_libm_paths_equal_numpy():
    # The kernel steps eight agents at a time; a block whose angles all lie in [-1, 1]
    # takes the sine and cosine series, one with a larger angle libm's. 19 agents: two
    # full blocks (the first small angles, the second with yaws and rolls beyond 1 rad)
    # and a partial one (its lanes past the fleet's end never written).
    rng = np.random.default_rng(5)
    N = 19
    x0 = rng.normal(0, 0.3, (N, 12))
    x0[:8, 6:9] = rng.uniform(-0.9, 0.9, (8, 3))
    x0[8:16, 8] = rng.uniform(-7.0, 7.0, 8)
    x0[9, 6] = 1.3
    c, n = _twins(lambda k: QuadrotorFleet("p", N, x0=x0, substeps=2, array_ports=True,
                                           kernel=k))

    def inputs(k):
        return {"f_t": rng.uniform(10, 30, (N, 1)), "torque": rng.normal(0, 0.2, (N, 3)),
                "noise": rng.normal(0, 0.5, (N, 3)), "disturbance": rng.normal(0, 0.5, (N, 3))}

    _drive((c, n), inputs, 20, after=lambda b: b.x)
    assert np.abs(n.x[:8, 6:9]).max() < 1.0 and np.abs(n.x[8:16, 8]).max() > 1.0


def test_attitude_error_wraps_yaw_and_differences_the_reference():
    rng = np.random.default_rng(2)
    c, n = _twins(lambda k: AttitudeError("e", 0.01, instances=5, kernel=k))

    def inputs(k):
        X = rng.normal(0, 1.0, (5, 12))
        X[:, 8] = rng.uniform(-3 * np.pi, 3 * np.pi, 5)  # wraps on both sides
        return {"state": X, "attitude_ref": rng.normal(0, 1.0, (5, 3))}

    _drive((c, n), inputs, 30)


@pytest.mark.parametrize("topology,N,sparse", [("ring", 6, None), ("complete", 5, None),
                                               ("random", 40, True)])
def test_consensus_law_and_estimator(topology, N, sparse):
    rng = np.random.default_rng(3)
    topo = build_topology(topology, N, [0], 1.0)
    offs = rng.normal(0, 1, (N, 3))
    c, n = _twins(lambda k: ConsensusLaw("law", topo, 1.5, 2.5, offs, estimator_gain=20.0,
                                         array_ports=True, sparse=sparse, kernel=k))

    def inputs(k):
        return {"state": rng.normal(0, 1, (N, 12)), "reference": rng.normal(0, 1, 9)}

    _drive((c, n), inputs, 40, after=lambda b: b.a_hat)
    assert np.abs(n.a_hat).max() > 0.01


def test_consensus_law_with_a_sensing_range_follows_the_topology_in_force():
    rng = np.random.default_rng(4)
    topo = build_topology("complete", 6, [0], 1.0)
    c, n = _twins(lambda k: ConsensusLaw("law", topo, 1.0, 2.0, sensing_range=1.5,
                                         array_ports=True, kernel=k))

    def inputs(k):
        X = rng.normal(0, 1.0, (6, 12))
        return {"state": X, "reference": rng.normal(0, 1, 9)}

    _drive((c, n), inputs, 20, after=lambda b: b.a_hat)
    assert len(n.log.sequence) > 1


@pytest.mark.parametrize("lag", [None, 0.02])
def test_mixer_with_saturation_faults_and_lag(lag):
    rng = np.random.default_rng(5)
    faults = {0: [RotorFault(1, 0.6, 0.05)], 2: [RotorFault(3, 0.0, 0.1)]}
    c, n = _twins(lambda k: Mixer("mix", faults=faults, motor_tau=lag, instances=4, kernel=k))

    def inputs(k):
        return {"f_t": rng.uniform(0, 40, (4, 1)), "torque": rng.normal(0, 0.5, (4, 3))}

    _drive((c, n), inputs, 30)


def _designs(E=False, reference=False):
    A, B = attitude_error_model([0.0075, 0.0075, 0.013], 0.01)
    kw = dict(Np=10, Nc=4, Q=np.diag([100.0] * 3 + [1.0] * 3), R=0.1 * np.eye(3),
              u_min=np.full(3, -0.08), u_max=np.full(3, 0.08), du_min=np.full(3, -0.01),
              du_max=np.full(3, 0.01), E=B if E else None)
    mpc = LinearMPC(A, B, **kw, reference=reference)
    tube = TubeMPC(A, B, **kw, w_bar=np.full(6, 1e-5))
    return mpc, tube


@pytest.mark.parametrize("E,reference", [(False, False), (True, True)])
def test_mpc_controller_fast_path_and_qp_rows(E, reference):
    rng = np.random.default_rng(6)
    mpc, _ = _designs(E, reference)
    N = 6
    c, n = _twins(lambda k: MPCController("m", mpc, instances=N, period=0.01, kernel=k))

    def inputs(k):
        # mostly small errors (unconstrained), some large (the QP, bounds active)
        X = rng.normal(0, 2e-4, (N, 6)) * np.where(rng.random((N, 1)) < 0.3, 100.0, 1.0)
        u = {"x": X}
        if reference:
            u["r"] = rng.normal(0, 1e-4, (N, 6))
        if E:
            u["d"] = rng.normal(0, 1e-4, (N, 3))
        return u

    _drive((c, n), inputs, 40, after=lambda b: b.plans)
    counts = n.counts
    assert counts[:, 0].sum() > 0 and counts[:, 1].sum() > 0  # both paths were taken
    np.testing.assert_array_equal(c.counts, counts)


def test_tube_controller_fast_path_qp_and_projection():
    rng = np.random.default_rng(7)
    _, tube = _designs()
    N = 6
    c, n = _twins(lambda k: TubeController("t", tube, instances=N, period=0.01, kernel=k))

    def inputs(k):
        X = rng.normal(0, 0.02, (N, 6)) * np.where(rng.random((N, 1)) < 0.3, 30.0, 1.0)
        return {"x": X}

    _drive((c, n), inputs, 40, after=lambda b: np.hstack([b.z, b.v, b.plans]))
    np.testing.assert_array_equal(c.counts, n.counts)
    np.testing.assert_array_equal(c.projected, n.projected)
    assert n.counts[:, 1].sum() > 0 and n.projected.sum() > 0


@pytest.mark.parametrize("hysteresis,dwell", [(0.0, 0.0), (0.004, 0.03)])
def test_switching_controller_modes_jumps_and_inputs(hysteresis, dwell):
    rng = np.random.default_rng(8)
    mpc, tube = _designs()
    N = 8

    c, n = _twins(lambda k: attitude_switch("ctrl", mpc, tube, 0.01, eps=0.02,
                                            hysteresis=hysteresis, dwell=dwell, instances=N,
                                            kernel=k))
    kinds = [{type(srv).__name__ for srv in servers} for b in (c, n) for servers in b._servers]
    assert kinds == [{"partial"}] * 2 + [{"_Reference"}] * 2

    def inputs(k):
        return {"x": rng.normal(0, 0.02, (N, 6))}

    _drive((c, n), inputs, 80, after=lambda b: b.mode_index.astype(float))
    assert len(n.jumps) > 10
    assert [(j.t, j.instance, j.edge, j.guard) for j in c.jumps] == \
        [(j.t, j.instance, j.edge, j.guard) for j in n.jumps]


class _Src(Block):
    """Family inputs: a guard signal per instance that crosses zero often."""

    def __init__(self, N):
        super().__init__("src", outputs={"g": (N, 1)})
        self.N = N

    def output(self, t):
        # fast and slow crossings: some instances stay long enough in B for B->C
        self.y["g"] = np.sin(np.geomspace(40.0, 2.0, self.N) * t + np.arange(self.N))[:, None]


def _family(kernel, N=5):
    def g(t, x, u):
        return u["g"][:, 0]

    edges = [Edge("A", "B", g, +1, hysteresis=0.1), Edge("B", "A", g, -1, dwell=0.05),
             Edge("B", "C", None, dwell=0.2, priority=1), Edge("C", "A", g, +1)]
    return HybridFamily("fam", N, ["A", "B", "C"], edges, "A", inputs={"g": (N, 1)},
                        feedthrough=True, kernel=kernel)


def test_family_round_with_timed_edges_priority_and_dwell_equals_numpy():
    traces = []
    for kernel in ("c", "numpy"):
        d = Diagram([_Src(5), _family(kernel)])
        d.connect("src.g", "fam.g")
        traces.append(Master(d, 0.01).run(3.0))
    c, n = traces
    np.testing.assert_array_equal(c.modes["fam"], n.modes["fam"])
    assert [(j.t, j.instance, j.edge) for j in c.jumps] == \
        [(j.t, j.instance, j.edge) for j in n.jumps]
    assert {j.edge for j in n.jumps} == {"A->B", "B->A", "B->C", "C->A"}


def test_family_kernel_reports_a_nan_guard_and_zeno_like_numpy():
    for kernel in ("c", "numpy"):
        fam = _family(kernel, 3)
        fam.initialize(0.0)
        fam.u["g"] = np.array([[0.0], [np.nan], [0.0]])
        with pytest.raises(Exception, match=r"guard of edge 'A->B' is NaN at t = 0 s for "
                                            r"instance\(s\) \[1\]"):
            fam.settle(0.0)

    def always(t, x, u):
        return np.ones(2)

    for kernel in ("c", "numpy"):
        fam = HybridFamily("z", 2, ["A", "B"], [Edge("A", "B", always), Edge("B", "A", always)],
                           "A", kernel=kernel, max_jumps=5)
        fam.initialize(0.0)
        with pytest.raises(ZenoError, match=r"instance\(s\) \[0, 1\] jumped more than 5 times"):
            fam.settle(0.0)


def test_closed_loop_paper_runs_agree_with_numpy(monkeypatch):
    from hycosim.studies.scenario import load_scenario
    from hycosim.studies.simulation import simulate_scenario

    for name, duration in (("paper-noise", 6.0), ("paper-fault", 14.0)):
        sc = load_scenario(name, {"duration": duration})
        runs = []
        for env in ("numpy", "auto"):
            monkeypatch.setenv("HYCOSIM_KERNEL", env)
            runs.append(simulate_scenario(sc, "hybrid")[:2])
        (a, sa), (b, sb) = runs
        assert sa["status"] == sb["status"]
        for k in a.signals:
            np.testing.assert_allclose(b.signals[k], a.signals[k], rtol=0, atol=1e-9)
        assert [(j.t, j.instance) for j in a.jumps] == [(j.t, j.instance) for j in b.jumps]
        assert len(a.jumps) > 0


def test_kernel_choice_and_buffers_are_checked(monkeypatch):
    with pytest.raises(ParameterError, match=r"`kernel` must be 'auto', 'c' or 'numpy'; "
                                             r"got 'fortran'"):
        PositionLayer("l", instances=2, kernel="fortran")
    with pytest.raises(ParameterError, match=r"`kernel` = 'c' needs the compiled kernels, which "
                                             r"could not be built here"):
        choose("c", lambda: None)
    assert choose("auto", lambda: None) is None
    monkeypatch.setenv("HYCOSIM_KERNEL", "numpy")
    assert not _compiled(PositionLayer("l", instances=2))
    assert _compiled(PositionLayer("l", instances=2, kernel="c"))
    with pytest.raises(ValueError, match=r"buffer 'x' must be C-contiguous"):
        Buffers(x=np.zeros((4, 4))[:, 1])


def test_a_design_too_big_for_the_kernels_keeps_numpy():
    from hycosim.components.control.compiled import fits

    A, B = np.array([[1.0, 0.01], [0.0, 1.0]]), np.array([[0.0], [0.01]])
    big = LinearMPC(A, B, Np=300, Nc=300, Q=np.eye(2), R=np.eye(1), u_min=-1.0, u_max=1.0,
                    du_min=-0.1, du_max=0.1)  # v has 2 Nc m = 600 > 512 entries
    assert not fits(big) and fits(_designs()[0])
    assert MPCController("m", big, instances=3, kernel="c")._lib is None
    assert not fits(_designs()[1].nominal, 65, 3)


def test_nan_inputs_stay_nan_as_in_numpy():
    """C's fmin/fmax would drop a NaN; the kernels keep numpy's propagation."""
    for make, inputs in [
        (lambda k: Mixer("mix", instances=2, kernel=k),
         {"f_t": np.array([[np.nan], [20.0]]), "torque": np.zeros((2, 3))}),
        (lambda k: PositionLayer("l", instances=2, kernel=k),
         {"accel": np.array([[np.nan, 0.0, 0.0], [0.0, 0.0, 0.0]]), "state": np.zeros((2, 12)),
          "psi_ref": np.zeros(1)})]:
        c, n = _twins(make)
        for b in (c, n):
            b.initialize(0.0)
            b.u.update({p: v.copy() for p, v in inputs.items()})
            b.output(0.0)
        for p in n.y:
            np.testing.assert_array_equal(c.y[p], n.y[p])
        assert np.isnan(n.y["f_t"][0, 0])


class _Bang(ControllerBlock):  # a user's controller: it implements _control only
    def _control(self, t, idx):
        return -np.sign(self.rows("x")[idx][:, :3])


def test_a_controller_subclass_with_its_own_control_runs_under_auto():
    blk = _Bang("bang", 6, 3, instances=4, period=0.01)
    assert blk._lib is None and MPCController._compiles() and not _Bang._compiles()
    blk.initialize(0.0)
    blk.u["x"] = np.ones((4, 6))
    blk.output(0.0)
    np.testing.assert_array_equal(blk.y["u"], -np.ones((4, 3)))


def test_guards_of_a_round_see_its_start_and_skip_empty_modes():
    """Both paths: the guards of a round are evaluated at its start, so an edge's reset
    does not change what a later edge of the same round sees; no guard of an edge
    leaving an empty mode is called."""
    calls = []

    def g1(t, x, u):
        return x[:, 0] - 0.5

    def g2(t, x, u):  # every instance reads instance 0's state
        return np.full(len(x), x[0, 0] - 0.5)

    def zero(t, x, u, idx):
        return np.zeros((len(idx), 1))

    def g_from_c(t, x, u):
        calls.append(t)
        return np.ones(len(x))

    for kernel in ("c", "numpy"):
        calls.clear()
        fam = HybridFamily("f", 2, ["A", "B", "C"],
                           [Edge("A", "B", g1, reset=zero), Edge("A", "C", g2),
                            Edge("C", "A", g_from_c, priority=-1)], "A",
                           x0=[[1.0], [0.0]], kernel=kernel)
        fam.initialize(0.0)
        fam.settle(0.0)
        # instance 0 takes A->B (its reset zeroes x0); instance 1 still sees x0 = 1 in
        # that round and takes A->C; the next round C->A fires for it, and then A->C
        # is off (x0 = 0) and A->B too (x1 = 0)
        assert [fam.mode_names[i] for i in fam.mode_index] == ["B", "A"], kernel
        assert [(j.instance, j.edge) for j in fam.jumps] == [(0, "A->B"), (1, "A->C"),
                                                            (1, "C->A")]
        assert len(calls) == 1  # C was empty in round 1: its guard only ran in round 2


class _NaNSource(Block):
    def __init__(self):
        super().__init__("src", outputs={"g": (3, 1)})

    def output(self, t):
        self.y["g"] = np.array([[1.0], [np.nan if t > 0.02 else 1.0], [1.0]])


def test_a_nan_is_blamed_on_the_block_that_made_it_not_on_its_consumer():
    def g(t, x, u):
        return u["g"][:, 0]

    for kernel in ("c", "numpy"):
        fam = HybridFamily("fam", 3, ["A", "B"], [Edge("A", "B", g)], "A",
                           inputs={"g": (3, 1)}, feedthrough=True, kernel=kernel)
        d = Diagram([_NaNSource(), fam])
        d.connect("src.g", "fam.g")
        with pytest.raises(SimulationError, match=r"block 'src' set output 'g' to a non-finite "
                                                  r"value at index \(1, 0\) at t = 0.03 s") as e:
            Master(d, 0.01).run(0.1)
        assert e.value.block == "src" and len(e.value.trace) == 3


def test_rollback_on_the_compiled_blocks_equals_numpy():
    """get_state / set_state (event location's rollback) on the compiled paths."""
    rng = np.random.default_rng(9)
    mpc, tube = _designs()
    topo = build_topology("ring", 5, [0], 1.0)
    makers = [lambda k: PositionLayer("l", instances=5, observer_bandwidth=5.0, kernel=k),
              lambda k: ConsensusLaw("law", topo, 1.0, 2.0, array_ports=True, kernel=k),
              lambda k: attitude_switch("s", mpc, tube, 0.01, eps=0.02, instances=5,
                                        kernel=k)]
    feeds = [lambda: {"accel": rng.normal(0, 3, (5, 3)), "state": rng.normal(0, .3, (5, 12)),
                      "psi_ref": rng.normal(0, 1, 1)},
             lambda: {"state": rng.normal(0, 1, (5, 12)), "reference": rng.normal(0, 1, 9)},
             lambda: {"x": rng.normal(0, 0.02, (5, 6))}]
    for make, feed in zip(makers, feeds, strict=True):
        c, n = _twins(make)
        inputs = [feed() for _ in range(12)]
        outs = []
        for b in (c, n):
            b.initialize(0.0)
            for k, u in enumerate(inputs[:6]):
                b.u.update({p: v.copy() for p, v in u.items()})
                b.output(k * 0.01)
                b.do_step(k * 0.01, 0.01)
            snap = b.get_state()
            for k, u in enumerate(inputs[6:]):  # advance, roll back, advance again
                b.u.update({p: v.copy() for p, v in u.items()})
                b.output((6 + k) * 0.01)
                b.do_step((6 + k) * 0.01, 0.01)
            b.set_state(snap)
            seen = []
            for k, u in enumerate(inputs[6:]):
                b.u.update({p: v.copy() for p, v in u.items()})
                b.output((6 + k) * 0.01)
                seen.append({p: np.array(v, dtype=float) for p, v in b.y.items()})
                b.do_step((6 + k) * 0.01, 0.01)
            outs.append(seen)
        for a, b in zip(*outs, strict=True):
            for p in a:
                np.testing.assert_allclose(a[p], b[p], rtol=0, atol=TOL)


def test_the_tube_nominal_state_is_flushed_to_zero_before_subnormals():
    """The nominal system converges geometrically to 0; both paths flush it below TINY,
    so a long stay in the tube never computes on subnormal numbers (~100x slower)."""
    from hycosim.components.control.tube import TINY

    _, tube = _designs()
    c, n = _twins(lambda k: TubeController("t", tube, instances=2, period=0.01, kernel=k))
    for b in (c, n):
        b.initialize(0.0)
        for k in range(6000):  # it shrinks about 1e-16 times in 500 steps
            b.u["x"] = np.full((2, 6), 1e-3) if k == 0 else np.zeros((2, 6))
            b.output(k * 0.01)
        tiny = np.abs(np.hstack([b.z, b.v]))
        assert not ((tiny > 0) & (tiny < TINY)).any()
        assert (b.z == 0).all() and (b.v == 0).all()
    np.testing.assert_array_equal(c.y["u"], n.y["u"])


def test_inf_norm_guard_in_the_compiled_round_equals_its_numpy_call():
    """The round computes InfNormGuard rows itself; values, jumps (with the guard values
    recorded) and the NaN error match the numpy round, and bad columns are refused."""
    from hycosim.automaton.family import InfNormGuard

    rng = np.random.default_rng(11)
    g = InfNormGuard("x", (1, 4), 0.5)
    X = rng.normal(0, 0.5, (6, 5))
    np.testing.assert_array_equal(g(0.0, None, {"x": X}), np.abs(X[:, 1:4]).max(axis=1) - 0.5)
    fams = [HybridFamily("f", 6, ["A", "B"], [Edge("A", "B", g, hysteresis=0.05),
                                               Edge("B", "A", g, -1, dwell=0.02)], "A",
                         inputs={"x": (6, 5)}, feedthrough=True, kernel=k) for k in ("c", "numpy")]
    assert fams[0]._norm_ids == {id(g)}
    for f in fams:
        f.initialize(0.0)
    for k in range(60):
        X = rng.normal(0, 0.5, (6, 5))
        for f in fams:
            f.u["x"] = X.copy()
            f.settle(k * 0.01)
        np.testing.assert_array_equal(fams[0].mode_index, fams[1].mode_index)
    c, n = ([(j.t, j.instance, j.edge, j.j, j.guard) for j in f.jumps] for f in fams)
    assert c == n and len(n) > 20
    for f in fams:
        f.u["x"] = np.where(np.arange(5) == 2, np.nan, 0.0) * np.ones((6, 1))
        with pytest.raises(SimulationError, match=r"the guard of edge '(A->B|B->A)' is NaN"):
            f.settle(1.0)
    with pytest.raises(ParameterError, match=r"`columns` must be \(lo, hi\) with 0 <= lo < hi; "
                                             r"got \(3, 3\)"):
        InfNormGuard("x", (3, 3), 0.1)


def test_tube_solve_fast_path_equals_the_checked_path(monkeypatch):
    """TubeMPC.solve's compiled single call against the numpy path over a closed loop
    whose nominal moves are sometimes constrained (the QP, taken by the checked path)."""
    _, proto = _designs()
    A, B = proto.A, proto.B
    runs = []
    for env in ("auto", "numpy"):
        monkeypatch.setenv("HYCOSIM_KERNEL", env)
        tube = TubeMPC(A, B, Np=6, Nc=3, Q=np.diag([100.0] * 3 + [1.0] * 3), R=0.1 * np.eye(3),
                       u_min=np.full(3, -0.08), u_max=np.full(3, 0.08),
                       du_min=np.full(3, -0.01), du_max=np.full(3, 0.01),
                       w_bar=np.full(6, 1e-5))
        rng = np.random.default_rng(5)
        x, u = rng.normal(0, 0.02, 6), np.zeros(3)
        tube.start(x, u)
        out = []
        for k in range(60):
            u = tube.solve(x, u)
            out.append(np.r_[u, tube.z, tube.v_prev, tube.nominal.plan])
            x = A @ x + B @ u + rng.normal(0, 1e-5, 6) * (30.0 if k % 20 == 0 else 1.0)
        runs.append((np.array(out), tube.clipped, tube.nominal.fallbacks,
                     tube._one is not False))
    (a, ca, fa, compiled), (b, cb, fb, numpy_) = runs
    assert compiled and not numpy_
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
    assert (ca, fa) == (cb, fb)
    with pytest.raises(ParameterError, match=r"`d` is not used and `r` not used by this tube"):
        tube.solve(x, u, d=np.zeros(3))


def test_every_kernel_source_ships_with_the_package():
    # the build reads its C from the installed package: each library's sources and
    # headers must be package data (pyproject.toml), or a non-editable install has none
    import tomllib
    from pathlib import Path

    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())
    data = cfg["tool"]["setuptools"]["package-data"]
    dirs = cfg["tool"]["setuptools"]["package-dir"]
    root = ROOT
    libraries = {acc.library.stem: acc.library for acc in _ours().values()}
    for lib in libraries.values():
        for f in [*lib.sources, *lib.headers]:
            pkg = next(p for p, d in dirs.items() if p != "hycosim" and
                       f.resolve().is_relative_to(root / d))
            rel = f.resolve().relative_to(root / dirs[pkg]).as_posix()
            assert any(Path(rel).match(g) and rel.count("/") == g.count("/")
                       for g in data.get(pkg, [])), f"{rel} of {lib.stem!r} is not package data"
