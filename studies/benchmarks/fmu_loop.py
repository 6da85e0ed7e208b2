"""The master's cost on systems of FMUs against plain fmpy masters, in one process,
initialisation included (both sides time from loading the FMUs to the last step).

Three systems of our FMUs (FMI 2.0 co-simulation, fmus/models.py):

- ``crane-jacobi``: ``crane`` and ``ctrl`` (Modelica-style names), an algebraic loop
  (both have direct feedthrough) broken by Jacobi, a linear transformation (factor 0.5,
  offset 0.1) on the wire ``ctrl.act.f`` -> ``crane.f.u[1]``; each FMU leaves
  initialisation at its start values (``initialization='start'``), as the plain loop
  does: one ``getReal``, one ``setReal`` and one ``doStep`` per FMU per step;
- ``dmo-connected``: the dual-mass oscillator split in two FMUs (``mass``, ``coupling``),
  Gauss-Seidel, initialised across the connections (the default): the plain master
  repeats the exchange in initialisation mode to a fixed point, then steps;
- ``crane-iterate``: ``crane`` and ``ctrl`` with the loop solved at every communication
  point (``scheme='iterate'``); the plain master repeats the exchange until the values
  stop changing (1e-15), at every point and in initialisation.

Each pair gives the same trace (the difference is reported: 0.0 for the first two, the
loops' tolerance for the third).

``--c-loop``: ``crane-jacobi``, and ``ssp-ring`` (an SSP archive of four vdp FMUs in a
ring, ``V<i>.f`` from ``V<i-1>.x0`` through the same linear transformation, read by
``read_ssp``, Jacobi, the FMUs leaving initialisation at their start values; its C loop
is ``k_ring``, one ``fmi2GetReal`` of both outputs, one ``fmi2SetReal`` and one
``fmi2DoStep`` per FMU per step), each against a C loop calling the same FMUs
(``fmu_loop_baseline.c``, built with the project's compiler finder,
:func:`hycosim.automaton.native.compile_library`: per step one ``fmi2GetReal`` of every
output of each FMU, the sample recorded, one ``fmi2SetReal`` of each FMU's connected
inputs, one ``fmi2DoStep`` each), alternating in this process. Both sides run from
loading the FMUs to the last step; the CPU per macro step is the difference between a
run of ``--steps`` and one of a fifth of them, over the steps between (so loading and
initialising cancel), and the whole-run times are reported beside it. hycosim's side
is the master with its compiled FMU loop (``components/fmi/loop.py``;
``trace.meta["compiled_loop"]``); ``HYCOSIM_KERNEL_OFF=fmu_loop`` measures its Python
loop instead. Rounds alternate between the two; the report is the
median per macro step of each and the median of the per-round ratios, in CPU time of
this process (``time.process_time``: a shared machine's other processes then inflate
both sides alike), with the quartiles of the ratios. Absolute microseconds depend on
the machine; the ratio, measured back to back in one process, is what to compare.
Both sides record the same signals of every step (crane-jacobi five, ssp-ring eight:
hycosim into the trace's arrays, the C loop into one array of rows). ``--system``
picks one system.

``--c-loop --callgrind``: the same comparison in instructions (valgrind's callgrind,
which a loaded machine does not change): each side runs in a child of ``--steps`` and
one of a fifth of them, and the difference over the steps between is reported, counted
inside the native calls made through ctypes (``ffi_call``: the loops and the FMUs; the
C loop's whole run is one such call) and in the whole process (Python's part of the
run, the trace's allocation and its times included). The master's calls of its loop
grow while each takes less than a wall-clock time, which the children scale by
valgrind's slowdown (:data:`VALGRIND_SLOWDOWN`) so that they grow as without it.

    python studies/benchmarks/fmu_loop.py [--steps 20000] [--rounds 7] [--system NAME]
    python studies/benchmarks/fmu_loop.py --c-loop [--steps 1000000] [--rounds 21]
    python studies/benchmarks/fmu_loop.py --c-loop --callgrind [--steps 30000]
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


SYSTEMS = ("crane-jacobi", "dmo-connected", "crane-iterate")
#: the systems against a C loop (--c-loop)
C_SYSTEMS = ("crane-jacobi", "ssp-ring")
NAMES = {"crane-jacobi": ["crane.body.x", "crane.body.v", "crane.sensor.y[1]",
                          "crane.sensor.y[2]", "ctrl.act.f"],
         "crane-iterate": ["crane.body.x", "crane.sensor.y[1]", "ctrl.act.f"],
         "dmo-connected": ["mass.x", "mass.v", "coupling.F"]}


def hycosim_loop(system: str, paths: dict, steps: int, stack: bool = True):
    """The system as a hycosim diagram; returns (trace as an array, or None without
    ``stack``, and seconds; the array is made after the clock stops)."""
    t0 = time.process_time()
    if system == "dmo-connected":
        d = Diagram([FMUBlock("mass", paths["mass"], outputs={"x": "x", "v": "v"}),
                     FMUBlock("coupling", paths["coupling"], outputs={"F": "F"})])
        d.connect("mass.x", "coupling.x1")
        d.connect("mass.v", "coupling.v1")
        d.connect("coupling.F", "mass.F")
        m = Master(d, H, progress=False)
    else:
        d = Diagram([FMUBlock("crane", paths["crane"]), FMUBlock("ctrl", paths["ctrl"])])
        d.connect("crane.sensor.y[1]", "ctrl.meas.y[1]")
        d.connect("crane.sensor.y[2]", "ctrl.meas.y[2]")
        jacobi = system == "crane-jacobi"
        d.connect("ctrl.act.f", "crane.f.u[1]",
                  transform=LinearTransform(FACTOR, OFFSET) if jacobi else None)
        m = Master(d, H, scheme="jacobi" if jacobi else "iterate", progress=False,
                   initialization="start" if jacobi else "connected")
    tr = m.run(steps * H)
    wall = time.process_time() - t0
    return (np.column_stack([tr[n][:, 0] for n in NAMES[system]]) if stack else None), wall


def _open(paths: dict, names) -> tuple[dict, dict]:
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    fmus, vrs = {}, {}
    for name in names:
        md = read_model_description(paths[name])
        vrs[name] = {x.name: x.valueReference for x in md.modelVariables}
        f = FMU2Slave(guid=md.guid, unzipDirectory=extract(paths[name]),
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
        f.instantiate()
        f.setupExperiment(startTime=0.0)
        f.enterInitializationMode()
        fmus[name] = f
    return fmus, vrs


def _close(fmus: dict) -> None:
    for f in fmus.values():
        f.terminate()
        f.freeInstance()


def fmpy_loop(system: str, paths: dict, steps: int):
    """The same system written directly on fmpy; returns (array, seconds)."""
    t0 = time.process_time()
    if system == "dmo-connected":
        out = _fmpy_dmo(paths, steps)
    elif system == "crane-iterate":
        out = _fmpy_iterate(paths, steps)
    else:
        out = _fmpy_jacobi(paths, steps)
    return out, time.process_time() - t0


def _fmpy_jacobi(paths: dict, steps: int) -> np.ndarray:
    fmus, vrs = _open(paths, ("crane", "ctrl"))
    fc, fk, vc, vk = fmus["crane"], fmus["ctrl"], vrs["crane"], vrs["ctrl"]
    for f in fmus.values():
        f.exitInitializationMode()
    c_out = [vc[n] for n in ("body.x", "body.v", "sensor.y[1]", "sensor.y[2]")]
    c_in, k_in, k_out = [vc["f.u[1]"]], [vk["meas.y[1]"], vk["meas.y[2]"]], [vk["act.f"]]
    u_c, u_k = [0.0], [0.0, 0.0]
    out = np.empty((steps + 1, 5))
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
        fc.setReal(c_in, [FACTOR * yk[0] + OFFSET])
        fk.setReal(k_in, [yc[2], yc[3]])
        fc.doStep(t, H)
        fk.doStep(t, H)
    _close(fmus)
    return out


def _fmpy_dmo(paths: dict, steps: int) -> np.ndarray:
    fmus, vrs = _open(paths, ("mass", "coupling"))
    fm, fc, vm, vc = fmus["mass"], fmus["coupling"], vrs["mass"], vrs["coupling"]
    m_out, m_in = [vm["x"], vm["v"]], [vm["F"]]
    c_in, c_out = [vc["x1"], vc["v1"]], [vc["F"]]

    def exchange():
        xv = fm.getReal(m_out)
        fc.setReal(c_in, xv)
        f = fc.getReal(c_out)
        fm.setReal(m_in, f)
        return xv + f

    last = exchange()
    for _ in range(100):  # initialisation across the connections, to a fixed point
        now = exchange()
        if now == last:
            break
        last = now
    for f in fmus.values():
        f.exitInitializationMode()
    out = np.empty((steps + 1, 3))
    for k in range(steps + 1):
        xv = fm.getReal(m_out)
        fc.setReal(c_in, xv)
        f = fc.getReal(c_out)
        out[k] = xv + f
        if k == steps:
            break
        fm.setReal(m_in, f)
        fm.doStep(k * H, H)
        fc.doStep(k * H, H)
    _close(fmus)
    return out


def _fmpy_iterate(paths: dict, steps: int) -> np.ndarray:
    fmus, vrs = _open(paths, ("crane", "ctrl"))
    fc, fk, vc, vk = fmus["crane"], fmus["ctrl"], vrs["crane"], vrs["ctrl"]
    c_out = [vc["body.x"], vc["sensor.y[1]"], vc["sensor.y[2]"]]
    c_in, k_in, k_out = [vc["f.u[1]"]], [vk["meas.y[1]"], vk["meas.y[2]"]], [vk["act.f"]]

    def solve():
        last = None
        for _ in range(200):
            x, y1, y2 = fc.getReal(c_out)
            fk.setReal(k_in, [y1, y2])
            (u,) = fk.getReal(k_out)
            fc.setReal(c_in, [u])
            now = (y1, y2, u)
            if last is not None and max(abs(a - b) for a, b in zip(now, last, strict=True)) \
                    <= 1e-15 * (1.0 + max(abs(a) for a in now)):
                return x, y1, u
            last = now
        raise RuntimeError("the plain master's loop did not converge")

    solve()
    for f in fmus.values():
        f.exitInitializationMode()
    out = np.empty((steps + 1, 3))
    for k in range(steps + 1):
        out[k] = solve()
        if k == steps:
            break
        fc.doStep(k * H, H)
        fk.doStep(k * H, H)
    _close(fmus)
    return out


_BASELINE = None


def _baseline_library():
    """The C loop of ``fmu_loop_baseline.c`` (built once per process), or exit."""
    global _BASELINE
    if _BASELINE is None:
        from pathlib import Path

        from hycosim.automaton.native import Library, Signature

        sig = Signature("k_crane_jacobi", "int nc; int nk; int ik; int iy1; int iy2; "
                        "int64_t steps; double t0; double h; double factor; double offset; "
                        "const int64_t *fns; const int64_t *vrs; double *out", lowest=0)
        ring = Signature("k_ring", "int n; int64_t steps; double t0; double h; "
                         "double factor; double offset; const int64_t *fns; "
                         "const int64_t *vrs; double *out", lowest=0)
        lib = Library("fmu_baseline", [Path(__file__).resolve().parent /
                                       "fmu_loop_baseline.c"], [sig, ring])
        loaded = lib.load()
        if loaded is None:
            raise SystemExit("no C compiler: the C loop cannot be built")
        _BASELINE = (sig, loaded, ring)
    return _BASELINE


def c_loop(paths: dict, steps: int):
    """crane-jacobi through the C loop (fmu_loop_baseline.c); returns (array of
    body.x, body.v, sensor.y[1], sensor.y[2], act.f, seconds from loading)."""
    import ctypes

    from hycosim.components.fmi.ports import _unchecked

    t0 = time.process_time()
    sig, lib, _ = _baseline_library()
    fmus, vrs = _open(paths, ("crane", "ctrl"))
    fc, fk, vc, vk = fmus["crane"], fmus["ctrl"], vrs["crane"], vrs["ctrl"]
    for f in fmus.values():
        f.exitInitializationMode()
    c_out = ["body.x", "body.v", "sensor.y[1]", "sensor.y[2]"]
    arrays = [(ctypes.c_uint32 * len(v))(*v) for v in
              ([vc[n] for n in c_out], [vc["f.u[1]"]], [vk["act.f"]],
               [vk["meas.y[1]"], vk["meas.y[2]"]])]
    fns = np.array([x for f in (fc, fk) for x in (
        ctypes.c_void_p(f.component).value,
        *(ctypes.cast(_unchecked(f, n), ctypes.c_void_p).value
          for n in ("fmi2SetReal", "fmi2GetReal")),
        ctypes.cast(f._functions["fmi2DoStep"], ctypes.c_void_p).value)], dtype=np.int64)
    out = np.empty((steps + 1, 5))
    call = sig.bind(lib, nc=4, nk=1, ik=0, iy1=2, iy2=3, steps=steps, t0=0.0, h=H,
                    factor=FACTOR, offset=OFFSET, fns=fns,
                    vrs=np.array([ctypes.addressof(a) for a in arrays], dtype=np.int64),
                    out=out)
    if call() != 0:
        raise RuntimeError("an FMI call of the C loop failed")
    _close(fmus)
    return out, time.process_time() - t0


RING = 4  # the FMUs of ssp-ring


def ring_ssp(folder: str, vdp: str, n: int = RING) -> str:
    """An SSP archive of ``n`` vdp FMUs ``V0`` .. in a ring: ``V<i>.f`` from
    ``V<i-1>.x0`` through a linear transformation (FACTOR, OFFSET); its path."""
    import zipfile
    from pathlib import Path

    ssd_ns = "http://ssp-standard.org/SSP1/SystemStructureDescription"
    ssc_ns = "http://ssp-standard.org/SSP1/SystemStructureCommon"
    connectors = ('<ssd:Connector name="x0" kind="output"/><ssd:Connector name="x1" '
                  'kind="output"/><ssd:Connector name="f" kind="input"/>')
    elements = "".join(
        f'<ssd:Component name="V{i}" type="application/x-fmu-sharedlibrary" '
        f'source="resources/vdp.fmu"><ssd:Connectors>{connectors}</ssd:Connectors>'
        f'</ssd:Component>' for i in range(n))
    connections = "".join(
        f'<ssd:Connection startElement="V{(i - 1) % n}" startConnector="x0" '
        f'endElement="V{i}" endConnector="f"><ssc:LinearTransformation factor="{FACTOR}" '
        f'offset="{OFFSET}"/></ssd:Connection>' for i in range(n))
    ssd = (f'<?xml version="1.0" encoding="UTF-8"?>\n<ssd:SystemStructureDescription '
           f'xmlns:ssd="{ssd_ns}" xmlns:ssc="{ssc_ns}" version="1.0" name="ring">'
           f'<ssd:System name="ring"><ssd:Elements>{elements}</ssd:Elements>'
           f'<ssd:Connections>{connections}</ssd:Connections></ssd:System>'
           f'</ssd:SystemStructureDescription>')
    path = Path(folder) / "ring.ssp"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("SystemStructure.ssd", ssd)
        z.write(vdp, "resources/vdp.fmu")
    return str(path)


def _ring_names(n: int = RING) -> list[str]:
    return [f"V{i}.{o}" for i in range(n) for o in ("x0", "x1")]


def hycosim_ring(ssp: str, steps: int, stack: bool = True):
    """ssp-ring through ``read_ssp`` and the master (Jacobi, the FMUs leaving
    initialisation at their start values); returns (array or None, seconds)."""
    from hycosim.components.fmi.ssp import read_ssp

    t0 = time.process_time()
    m = Master(read_ssp(ssp), H, scheme="jacobi", initialization="start", progress=False)
    tr = m.run(steps * H)
    wall = time.process_time() - t0
    return (np.column_stack([tr[n][:, 0] for n in _ring_names()]) if stack else None), wall


def c_ring(vdp: str, steps: int, n: int = RING):
    """ssp-ring through the C loop (``k_ring`` of fmu_loop_baseline.c); returns (array
    of every FMU's x0, x1, seconds from loading)."""
    import ctypes

    from hycosim.components.fmi.ports import _unchecked

    t0 = time.process_time()
    _, lib, sig = _baseline_library()
    names = [f"V{i}" for i in range(n)]
    fmus, vrs = _open({name: vdp for name in names}, names)
    for f in fmus.values():
        f.exitInitializationMode()
    v = vrs[names[0]]
    arrays = [(ctypes.c_uint32 * 2)(v["x0"], v["x1"]), (ctypes.c_uint32 * 1)(v["f"])]
    fns = np.array([x for f in fmus.values() for x in (
        ctypes.c_void_p(f.component).value,
        *(ctypes.cast(_unchecked(f, fn), ctypes.c_void_p).value
          for fn in ("fmi2SetReal", "fmi2GetReal")),
        ctypes.cast(f._functions["fmi2DoStep"], ctypes.c_void_p).value)], dtype=np.int64)
    out = np.empty((steps + 1, 2 * n))
    call = sig.bind(lib, n=n, steps=steps, t0=0.0, h=H, factor=FACTOR, offset=OFFSET,
                    fns=fns, vrs=np.array([ctypes.addressof(a) for a in arrays],
                                          dtype=np.int64), out=out)
    if call() != 0:
        raise RuntimeError("an FMI call of the C ring loop failed")
    _close(fmus)
    return out, time.process_time() - t0


def _sides(system: str, paths: dict):
    """The two runs of ``system`` (crane-jacobi or ssp-ring): name -> run(steps, stack)."""
    if system == "ssp-ring":
        return {"hycosim": lambda n, stack=True: hycosim_ring(paths["ring"], n, stack),
                "c": lambda n, stack=True: c_ring(paths["vdp"], n)}
    return {"hycosim": lambda n, stack=True: hycosim_loop("crane-jacobi", paths, n, stack),
            "c": lambda n, stack=True: c_loop(paths, n)}


def c_loop_report(paths: dict, steps: int, rounds: int, system: str = "crane-jacobi") -> dict:
    """hycosim against the C loop on ``system``, alternating: CPU per macro step (the
    difference of a run of ``steps`` and one of ``steps // 5``) and whole runs."""
    sides = _sides(system, paths)
    a, _ = sides["hycosim"](2000)
    b, _ = sides["c"](2000)
    short = max(1, steps // 5)
    per: dict[str, list[float]] = {"hycosim": [], "c": []}
    whole: dict[str, list[float]] = {"hycosim": [], "c": []}
    ratios, whole_ratios = [], []
    for r in range(rounds):
        got: dict[str, tuple[float, float]] = {}
        order = ("hycosim", "c") if r % 2 == 0 else ("c", "hycosim")
        for side in order:
            run = sides[side]
            t_short, t_long = run(short, False)[1], run(steps, False)[1]
            got[side] = ((t_long - t_short) / (steps - short), t_long)
        for side in per:
            per[side].append(got[side][0] * 1e6)
            whole[side].append(got[side][1])
        ratios.append(got["hycosim"][0] / got["c"][0])
        whole_ratios.append(got["hycosim"][1] / got["c"][1])
    return {"system": system, "steps": steps, "short_steps": short, "rounds": rounds,
            "max_abs_difference": float(np.max(np.abs(a - b))),
            "compiled_loop": _which_loop(paths, system),
            "hycosim_us_per_step": round(float(np.median(per["hycosim"])), 4),
            "c_us_per_step": round(float(np.median(per["c"])), 4),
            "ratio_per_step_median": round(float(np.median(ratios)), 3),
            "ratio_per_step_quartiles": [round(float(q), 3)
                                         for q in np.percentile(ratios, [25, 75])],
            "ratios_per_step": [round(x, 3) for x in ratios],
            "whole_run_s": {k: round(float(np.median(v)), 4) for k, v in whole.items()},
            "ratio_whole_run_median": round(float(np.median(whole_ratios)), 3)}


def _which_loop(paths: dict, system: str = "crane-jacobi"):
    if system == "ssp-ring":
        from hycosim.components.fmi.ssp import read_ssp

        m = Master(read_ssp(paths["ring"]), H, scheme="jacobi", initialization="start",
                   progress=False)
        return m.run(10 * H).meta.get("compiled_loop")
    d = Diagram([FMUBlock("crane", paths["crane"]), FMUBlock("ctrl", paths["ctrl"])])
    d.connect("crane.sensor.y[1]", "ctrl.meas.y[1]")
    d.connect("crane.sensor.y[2]", "ctrl.meas.y[2]")
    d.connect("ctrl.act.f", "crane.f.u[1]", transform=LinearTransform(FACTOR, OFFSET))
    tr = Master(d, H, scheme="jacobi", progress=False, initialization="start").run(10 * H)
    return tr.meta.get("compiled_loop")


#: valgrind's callgrind runs this loop about this many times slower than the machine.
VALGRIND_SLOWDOWN = 50


def _one(side: str, steps: int, system: str = "crane-jacobi") -> None:
    """One run of one side (``--one``), for a child under valgrind: the master's calls
    of its compiled loop grow while each takes less than a wall-clock time
    (``_FAST_CALL_S``), which is scaled by valgrind's slowdown, so that they grow as
    they do without it (else its Python between calls would count some 100 times)."""
    from hycosim.automaton import master

    master._FAST_CALL_S *= VALGRIND_SLOWDOWN
    with tempfile.TemporaryDirectory() as tmp:
        paths = _models(tmp)
        _sides(system, paths)[side](steps, False)


def _models(tmp: str) -> dict:
    """The FMUs of every system, and the ring's SSP, built into ``tmp``."""
    paths = {n: str(build_model(n, 2, tmp)) for n in ("crane", "ctrl", "mass", "coupling",
                                                       "vdp")}
    paths["ring"] = ring_ssp(tmp, paths["vdp"])
    return paths


def _instructions(side: str, steps: int, inside: bool, system: str) -> int:
    """Instructions of a child running ``side`` for ``steps`` (valgrind's callgrind;
    ``inside``: only those in native calls made through ctypes, ``ffi_call``)."""
    import os
    import re
    import subprocess
    import sys

    with tempfile.TemporaryDirectory() as tmp:
        cmd = ["valgrind", "--tool=callgrind", f"--callgrind-out-file={tmp}/cg.out",
               *(["--toggle-collect=ffi_call"] if inside else []),
               sys.executable, __file__, "--one", side, "--steps", str(steps),
               "--system", system]
        # the same dicts in every child; no BLAS threads, whose spinning would count
        env = dict(os.environ, PYTHONHASHSEED="0", OPENBLAS_NUM_THREADS="1",
                   OMP_NUM_THREADS="1")
        res = subprocess.run(cmd, capture_output=True, text=True, env=env, check=True)
    found = re.search(r"Collected : (\d+)", res.stderr)
    if found is None:
        raise RuntimeError(f"callgrind printed no count: {res.stderr[-500:]}")
    return int(found.group(1))


def callgrind_report(steps: int, system: str = "crane-jacobi") -> dict:
    """Instructions per macro step of ``system``, hycosim against the C loop: the
    difference of a child of ``steps`` and one of ``steps // 5``, over the steps between;
    inside native calls (the loops and the FMUs) and in the whole process (Python's
    part of the calls included)."""
    short = max(1, steps // 5)
    out: dict = {"system": system, "steps": steps, "short_steps": short}
    for where, inside in (("native_calls", True), ("whole_process", False)):
        per = {side: (_instructions(side, steps, inside, system) -
                      _instructions(side, short, inside, system)) / (steps - short)
               for side in ("hycosim", "c")}
        out[where] = {"hycosim_per_step": round(per["hycosim"], 1),
                      "c_per_step": round(per["c"], 1),
                      "ratio": round(per["hycosim"] / per["c"], 3)}
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=None,
                    help="macro steps (default 20000; --c-loop 1000000, with --callgrind 30000)")
    ap.add_argument("--rounds", type=int, default=None, help="default 7; --c-loop 21")
    ap.add_argument("--system", action="append", choices=sorted({*SYSTEMS, *C_SYSTEMS}),
                    default=None, help="one of the systems (repeatable; default all of "
                    f"{SYSTEMS}, with --c-loop of {C_SYSTEMS})")
    ap.add_argument("--c-loop", action="store_true",
                    help="crane-jacobi against a C loop of the same FMUs (see above)")
    ap.add_argument("--callgrind", action="store_true",
                    help="with --c-loop: instructions per macro step (valgrind), not CPU")
    ap.add_argument("--one", choices=("hycosim", "c"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.steps is None:
        args.steps = 30000 if args.callgrind else 1000000 if args.c_loop else 20000
    if args.rounds is None:
        args.rounds = 21 if args.c_loop else 7
    allowed = C_SYSTEMS if args.c_loop or args.callgrind or args.one else SYSTEMS
    bad = [x for x in args.system or () if x not in allowed]
    if bad:
        ap.error(f"--system {bad[0]} is not one of {allowed} here")
    if args.one:
        _one(args.one, args.steps, (args.system or ["crane-jacobi"])[0])
        return {}
    if args.callgrind:
        rep = {"systems": [callgrind_report(args.steps, x) for x in args.system or C_SYSTEMS]}
        print(json.dumps(rep, indent=2))
        return rep
    report = {"steps": args.steps, "rounds": args.rounds, "systems": {}}
    with tempfile.TemporaryDirectory() as tmp:
        paths = _models(tmp)
        if args.c_loop:
            import os

            rep = {"systems": [c_loop_report(paths, args.steps, args.rounds, x)
                               for x in args.system or C_SYSTEMS],
                   "load_average": round(os.getloadavg()[0], 2)}
            print(json.dumps(rep, indent=2))
            return rep
        for system in args.system or SYSTEMS:
            a, _ = hycosim_loop(system, paths, 200)
            b, _ = fmpy_loop(system, paths, 200)
            ours, base, ratios = [], [], []
            for r in range(args.rounds):
                if r % 2:
                    _, w_base = fmpy_loop(system, paths, args.steps)
                    _, w_ours = hycosim_loop(system, paths, args.steps)
                else:
                    _, w_ours = hycosim_loop(system, paths, args.steps)
                    _, w_base = fmpy_loop(system, paths, args.steps)
                ours.append(w_ours / args.steps * 1e6)
                base.append(w_base / args.steps * 1e6)
                ratios.append(w_ours / w_base)
            report["systems"][system] = {
                "max_abs_difference": float(np.max(np.abs(a - b))),
                "hycosim_us_per_step": float(np.median(ours)),
                "fmpy_us_per_step": float(np.median(base)),
                "ratio_median": float(np.median(ratios)),
                "ratios": [round(x, 3) for x in ratios]}
    print(json.dumps(report, indent=2))
    return report


if __name__ == "__main__":
    main()
