"""``hycosim stability``: a stability report for a formation topology and gains,
and (``--attitude SCENARIO``) for the scenario's switched MPC / tube-MPC attitude loop.

Writes ``report.md``, a self-contained ``report.html`` (figures embedded),
``report.json`` (P, eigenvalues, gain map, switched-loop result and the inputs)
and the figures as PNG into ``--out``. ``--check`` exits 1 when anything is not
stable; errors exit 2.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from hycosim.automaton.exceptions import ParameterError
from hycosim.automaton.jsonsafe import finite
from hycosim.components.formation.graph import Topology, build_topology
from hycosim.components.formation.stability import (
    DENSE_LIMIT,
    EXPM_LIMIT,
    SENSING_MAX_EDGES,
    StabilityResult,
    analyze,
    common_lyapunov,
    describe_mode,
    gain_map,
    root_locus,
    sensing_subtopologies,
)

if TYPE_CHECKING:
    from .scenario import Scenario

__all__ = ["MAX_DENSE_BYTES", "PLOT_LIMIT", "analysed_inputs", "answering", "attitude_analysis",
           "check_size", "parse_leaders", "register",
           "settling_text", "topology_figure", "write_report"]

#: Largest graph whose nodes and edges are drawn (beyond it the drawing is unreadable).
PLOT_LIMIT = 60

A_HS_DEFINITION = (
    "A_HS is the closed-loop matrix of the formation errors of ONE translational axis: "
    "d/dt [e; e'] = A_HS [e; e'] with A_HS = [[0, I_N], [-k1 G, -k2 G]] (eq. 55), where e "
    "stacks the N agents' position errors on that axis and G = G^D - G^A + G^L (eq. 21). "
    "The x, y and z axes are decoupled and identical (the 3-D system is A_HS kron I3), so "
    "one verdict holds for all three.")


def register(sub) -> None:
    p = sub.add_parser("stability", help="stability report of A_HS for a topology, and of a "
                                         "scenario's switched attitude loop",
                       description=__doc__.splitlines()[0].replace("``", ""))
    p.add_argument("--topology", default=None,
                   help="paper (default), ring, line, star, complete, grid, random, or a "
                        ".csv/.json/.graphml file")
    p.add_argument("--agents", type=int, default=None, help="agents of a built-in topology "
                                                            "(default 4)")
    p.add_argument("--leaders", default=None,
                   help="leaders by node id or 0-based index, e.g. uav1,uav4 or 0,2 "
                        "(default: the file's leaders, else 0)")
    p.add_argument("--pinning", type=float, default=None, help="leader pinning gain b_i "
                                                               "(default 1)")
    p.add_argument("--k1", type=float, default=None, help="position gain (default 1)")
    p.add_argument("--k2", type=float, default=None, help="velocity gain (default 2)")
    p.add_argument("--directed", action="store_true",
                   help="treat the graph as directed (a ring: each agent hears only its "
                        "predecessor)")
    p.add_argument("--sensing", action="store_true",
                   help="also search a common Lyapunov function over every topology a "
                        f"sensing range can make of this one (LMI; at most "
                        f"{SENSING_MAX_EDGES} edges)")
    p.add_argument("--attitude", metavar="SCENARIO", default=None,
                   help="also analyse the scenario's switched MPC / tube-MPC attitude loop; "
                        "the formation (topology, leaders, pinning, k1, k2) defaults to the "
                        "scenario's")
    from hycosim.studies.scenario import add_set_option

    add_set_option(p)
    p.add_argument("--out", default="stability-report", help="output folder")
    p.add_argument("--force", action="store_true",
                   help="replace an earlier report in --out")
    p.add_argument("--json", action="store_true", help="print report.json to stdout")
    p.add_argument("--allow-large", action="store_true",
                   help=f"analyse a graph whose dense matrices need more than "
                        f"{MAX_DENSE_BYTES / 2**30:g} GiB (refused by default, with the "
                        f"estimate)")
    p.add_argument("--check", action="store_true",
                   help="exit 1 when anything analysed is not stable (for CI gates)")
    p.set_defaults(func=run)


def parse_leaders(text: str | None) -> list[str] | None:
    """``"uav1, uav4"`` -> ``["uav1", "uav4"]``: ids or indices, resolved by the topology."""
    if text is None:
        return None
    out = [v.strip() for v in str(text).split(",") if v.strip()]
    if not out:
        raise ParameterError(f"`--leaders` must be comma-separated node ids or 0-based "
                             f"indices; got {text!r}.")
    return out


def _inputs(args: argparse.Namespace) -> dict:
    """The formation inputs: command line first, then the scenario's, then the defaults."""
    from hycosim.studies.scenario import load_scenario, parse_set

    f = {}
    sets = parse_set(getattr(args, "set", None))
    if args.attitude:
        sc = load_scenario(args.attitude, sets)
        fs = sc.formation
        f = {"topology": fs.topology, "agents": fs.agents, "leaders": fs.leaders,
             "pinning": fs.pinning, "k1": fs.k1, "k2": fs.k2}
    else:  # no scenario: --set names the formation keys this report reads
        keys = ("topology", "agents", "leaders", "pinning", "k1", "k2")
        for key, value in sets.items():
            if key.removeprefix("formation.") not in keys or not key.startswith("formation."):
                raise ParameterError(f"`--set` {key!r}: without --attitude only "
                                     f"{', '.join('formation.' + k for k in keys)} apply; "
                                     f"got {key}={value!r}.")
            f[key.removeprefix("formation.")] = value
    given = {"topology": args.topology, "agents": args.agents,
             "leaders": parse_leaders(args.leaders), "pinning": args.pinning, "k1": args.k1,
             "k2": args.k2}
    out = {"topology": "paper", "agents": 4, "leaders": None, "pinning": 1.0, "k1": 1.0,
           "k2": 2.0}
    out.update(f)
    out.update({k: v for k, v in given.items() if v is not None})
    out["directed"] = bool(args.directed)
    return out


def run(args: argparse.Namespace) -> int:
    from hycosim.automaton.progress import progress
    from hycosim.automaton.validate import nonnegative_float, positive_float

    from .output import OutputDir, provenance
    from .scenario import load_scenario, parse_set

    inp = _inputs(args)
    allow = getattr(args, "allow_large", False)
    if isinstance(inp["agents"], int):  # before the graph is built: 1e8 agents, say
        check_size(inp["agents"], inp["directed"], allow)
    topo = build_topology(inp["topology"], inp["agents"], inp["leaders"], inp["pinning"],
                          inp["directed"])
    check_size(topo.n, topo.directed, allow)
    positive_float("k1", inp["k1"]), nonnegative_float("k2", inp["k2"])  # before the folder
    steps = 2 + bool(args.sensing) + bool(args.attitude)
    # the folder first: a used --out is refused before minutes of analysis
    with OutputDir(args.out, REPORT_FILES, force=args.force, last="report.md") as out, \
            progress(steps, "stability", "step", enabled=not args.json) as bar, \
            _silent_on_error(bar):
        res = answering(analyze, topo, inp["k1"], inp["k2"])
        bar.update(note="A_HS analysed")
        sensing = None
        if args.sensing:
            sensing = answering(sensing_analysis, topo, res)
            bar.update(note="sensing-range LMI")
        attitude = None
        if args.attitude:
            attitude = answering(attitude_analysis, load_scenario(
                args.attitude, parse_set(getattr(args, "set", None))))
            bar.update(note="switched attitude loop")
        data = write_report(res, out.staging, common=sensing, attitude=attitude,
                            inputs=inp, provenance=provenance(getattr(args, "argv", None)))
        bar.update(note="report written")
    if args.json:
        print(json.dumps(data, indent=2))
    else:
        print("\n".join(_headline(res, sensing, attitude)))
        print(f"report: {Path(args.out) / 'report.md'} (also report.html, report.json)")
    if args.check and not data["all_stable"]:
        print(f"hycosim stability: check failed: {'; '.join(data['not_stable'])}",
              file=sys.stderr)
        return 1
    return 0


#: The most memory the report's dense matrices may take unless ``--allow-large``: the
#: spectrum of G comes from a dense N x N eigenvalue problem (the matrix, numpy's copy and
#: LAPACK's work: about 3 N^2 doubles symmetric, 5 N^2 general) in O(N^3) time.
MAX_DENSE_BYTES = 2 * 2**30


def check_size(n: int, directed: bool, allow: bool = False) -> None:
    """Refuse, before anything is allocated, a graph of ``n`` agents whose dense
    eigenvalue problem needs more than :data:`MAX_DENSE_BYTES`, with the estimate of its
    memory and floating-point operations (``allow``: go ahead)."""
    need = 8.0 * n * n * (5 if directed else 3)
    if allow or need <= MAX_DENSE_BYTES:
        return
    flops = (10.0 if directed else 4.0 / 3.0) * float(n) ** 3
    raise ParameterError(f"`--agents` = {n}: the spectrum of G is a dense {n} x {n} eigenvalue "
                         f"problem, about {need / 2**30:.3g} GiB and {flops:.2g} floating-point "
                         f"operations; the limit is {MAX_DENSE_BYTES / 2**30:g} GiB "
                         f"(--allow-large lifts it).")


#: The work of :func:`answering` left running in native code when a signal interrupted the
#: wait, as its ``finished`` events (``hycosim`` ends its process without finalising the
#: interpreter while one is unset).
ABANDONED: list = []


def answering(fn, *args):
    """``fn(*args)`` in a thread of its own while this one waits: a long LAPACK call
    (the dense spectrum of a large graph) holds the thread that makes it for minutes, and
    a signal must still reach the main thread within a fraction of a second (SIGINT,
    SIGTERM: ``KeyboardInterrupt`` here; the daemon thread dies with the process).

    The wait is on an event the work sets when it ends, not on ``Thread.join``: a join
    interrupted by the signal's exception marks the thread as stopped while it still runs
    (CPython 3.11's ``_wait_for_tstate_lock`` releases the running thread's lock when the
    acquire is interrupted), so ``is_alive()`` said False beside a live LAPACK call and the
    interpreter was finalised under it: a segfault at exit, one run in three."""
    import threading

    got: dict = {}
    finished = threading.Event()

    def work() -> None:
        try:
            got["value"] = fn(*args)
        except BaseException as exc:  # noqa: BLE001 - raised again in the caller's thread
            got["error"] = exc
        finally:
            finished.set()

    t = threading.Thread(target=work, name="hycosim-stability", daemon=True)
    try:
        t.start()
        while not finished.wait(0.1):
            pass
    except BaseException:
        # still inside LAPACK: the interpreter's finalisation must not run beside it (its
        # arrays freed under it: a segfault at exit); the command line ends the process
        if t.ident is not None:  # (a thread that never started has nothing running)
            ABANDONED.append(finished)
        raise
    t.join()
    if "error" in got:
        raise got["error"]
    return got["value"]


@contextlib.contextmanager
def _silent_on_error(bar):
    """No progress line after an error: bad input stays one line on stderr."""
    try:
        yield
    except BaseException:
        bar.enabled = False
        raise


def sensing_analysis(topo: Topology, res: StabilityResult) -> dict:
    """The common quadratic Lyapunov function over every topology the sensing range
    can make of ``topo`` (the report's ``common_lyapunov`` section)."""
    pairs = len({(min(i, j), max(i, j)) for i, j in topo.edge_set()})
    subs = sensing_subtopologies(topo)
    # (A is formed for every graph this small: the sensing analysis has few edges)
    mats = [analyze(t, res.k1, res.k2).A for t in subs]
    lmi = common_lyapunov([m for m in mats if m is not None])
    return {"subsets_checked": 2 ** pairs - 1, "topologies": len(subs), "found": lmi["found"],
            "max_eig": lmi["max_eig"], "status": lmi["status"], "statement": lmi["statement"],
            "limit_edges": SENSING_MAX_EDGES}


# -- the switched attitude loop ----------------------------------------------------------------
def attitude_analysis(scenario: str | Scenario) -> dict:
    """The switched MPC / tube-MPC attitude loop of a scenario (see
    :mod:`components.control.switching_stability`): both closed-loop matrices, the common
    quadratic Lyapunov function or the minimum dwell, and which of the scenario's
    hysteresis / dwell settings is covered."""
    from hycosim.components.control.switching_stability import (
        analyze_switching,
        switched_mpc_tube,
    )
    from hycosim.components.quadrotor.plant import QuadrotorParams
    from hycosim.studies.builder import controllers
    from hycosim.studies.scenario import load_scenario

    sc = load_scenario(scenario) if isinstance(scenario, str) else scenario
    p, c, h, dt = sc.plant, sc.controller, sc.controller["hybrid"], sc.dt
    params = QuadrotorParams(**{k: getattr(p, k) for k in ("m", "Ixx", "Iyy", "Izz", "l", "C",
                                                          "t_max", "g")})
    mpc, tube, _, _ = controllers(sc, params)
    modes = switched_mpc_tube(mpc, tube)
    dwell_steps = math.floor(h.dwell / dt + 1e-9)
    res = analyze_switching(modes.M, dwell_steps=dwell_steps)
    need = res["min_dwell_steps"]
    settings = []
    for label, hyst, dwell in (("scenario", h.hysteresis, h.dwell),
                               ("paper's exact switching", 0.0, 0.0)):
        steps = math.floor(dwell / dt + 1e-9)
        ok = need is not None and steps >= need
        settings.append({"setting": label, "hysteresis_rad": hyst, "dwell_s": dwell,
                         "dwell_steps": steps, "covered": bool(ok)})
    common = res["common"] or {}
    same = bool(np.allclose(mpc.Kx, tube.nominal.Kx) and np.allclose(mpc.Ku, tube.nominal.Ku))
    rho = {k: float(v) for k, v in res["spectral_radius"].items()}
    return {"scenario": sc.name, "source": sc.source,
            "dt": dt, "controller_kind": c.kind, "eps": h.eps,
            "Np": mpc.Np, "Nc": mpc.Nc, "state": modes.description,
            "spectral_radius": rho,
            "time_constant_s": {k: (-dt / math.log(v) if 0 < v < 1 else None)
                                for k, v in rho.items()},
            "common_lyapunov_found": bool(common.get("found")),
            "certificate": common.get("check"),
            "P": None if common.get("P") is None else np.asarray(common["P"]).tolist(),
            "min_dwell_steps": need,
            "min_dwell_s": None if need is None else need * dt,
            "dwell_lmi_steps": (res["dwell_lmi"] or {}).get("steps"),
            "dwell_lyapunov": {k: v for k, v in (res["dwell_lyapunov"] or {}).items()},
            "settings": settings, "stable": bool(res["covered"]),
            "statement": res["statement"],
            "same_nominal_law": same,
            "structure": ("The tube's nominal MPC has the primary MPC's weights and horizons, "
                          "so without a bound active the two modes differ only in the "
                          "ancillary feedback on the deviation e = x - z (e+ = (A + B K) e)."
                          if same else "The tube's nominal MPC differs from the primary."),
            "hysteresis_note": "A hysteresis band stops chattering but bounds no time between "
                               "switches (the error can cross the band in one step), so only "
                               "the dwell enters the guarantee.",
            "variants": "No offset-free or disturbance-estimate variant of the attitude "
                        "controllers exists in this version, so none is analysed.",
            "scope": "Scope: the statement holds where no bound of either QP is active (both "
                     "laws are then linear) for the disturbance-free model; steps with an "
                     "active bound (a piecewise-affine law) and the additive disturbance (the "
                     "tube's invariant set) are outside it.",
            "matrices": {k: v.tolist() for k, v in modes.M.items()},
            "_modes": modes}


# -- the report --------------------------------------------------------------------------------
#: What ``hycosim stability`` writes into ``--out`` (a rerun with --force replaces all of it).
REPORT_FILES = ("report.json", "report.md", "report.html", "poles.png", "gain_map.png",
                "root_locus.png", "topology.png", "attitude_switching.png")


def _write(path: Path, data: str | bytes) -> None:
    """Write one output file (the CLI writes into an OutputDir's staging folder, renamed
    into place when the report is complete)."""
    if isinstance(data, str):
        path.write_text(data)
    else:
        path.write_bytes(data)


def settling_text(res: StabilityResult) -> str | None:
    """One sentence on the 2 % settling of A_HS (see
    :func:`components.formation.stability.settling_time`), or None when not computed."""
    st = res.settling
    if st is None:
        return None
    est = f"the slowest eigenvalue alone gives ln(50)/sigma = {st['eigen_estimate_s']:.4g} s"
    if st["time_s"] is None:
        return (f"2 % settling within {st['bound_s']:.4g} s (an upper bound, from the Lyapunov "
                f"matrix: ||e^(A_HS t)|| <= sqrt(cond P) exp(-t / (2 lambda_max P)), which "
                f"accounts for non-normality; above {EXPM_LIMIT} agents the matrix exponential "
                f"is not evaluated); {est}.")
    longer = st["time_s"] > 1.1 * st["eigen_estimate_s"]
    return (f"2 % settling {st['time_s']:.4g} s: from then on ||e^(A_HS t)||_2, the largest "
            f"error over all unit initial errors, stays <= 0.02 (matrix exponential; peak "
            f"gain {st['peak_gain']:.4g} at t = {st['peak_t_s']:.3g} s); {est}"
            + (", which non-normality (transients passed along the graph) makes too short."
               if longer else "."))


def _headline(res: StabilityResult, sensing: dict | None, attitude: dict | None) -> list[str]:
    t = res.topology
    lines = [A_HS_DEFINITION,
             (f"Verdict for topology '{t.name}' ({t.n} agents, leaders {t.leader_ids}, "
             f"k1 = {res.k1:g}, k2 = {res.k2:g}): {res.verdict}"),
             f"Slowest mode: {describe_mode(res.slowest)}"
             + (f"; it lives mostly on agents {res.slowest_agents}." if res.slowest_agents
                else ".")]
    if settling_text(res):
        lines.append(f"Settling: {settling_text(res)}")
    if sensing:
        lines.append(f"Sensing range: {sensing['statement']}")
    if attitude:
        lines.append(f"Switched attitude loop ({attitude['scenario']}): {attitude['statement']}")
    return lines


def _not_stable(res: StabilityResult, sensing, attitude) -> list[str]:
    bad = []
    if not res.hurwitz:
        bad.append(f"A_HS is not Hurwitz (max Re {res.max_real_part:.4g})")
    if res.gain_condition_holds is False:
        bad.append(f"directed gain condition k2^2/k1 > {res.gain_bound:.4g} violated "
                   f"(k2^2/k1 = {res.k2 ** 2 / res.k1:.4g})")
    if sensing and not sensing["found"]:
        bad.append("no common Lyapunov function over the sensing-range topologies")
    if attitude and not attitude["stable"]:
        bad.append("switched attitude loop not covered")
    return bad


def analysed_inputs(res: StabilityResult, given: dict | None = None) -> dict:
    """What the report analysed (the topology as built, not as asked for): the topology's
    name, agents, leader ids, their pinning gains, directed, k1 and k2."""
    t = res.topology
    name = (given or {}).get("topology", t.name)
    return {"topology": name, "agents": t.n, "leaders": t.leader_ids,
            "pinning": [float(t.pinning[i]) for i in t.leaders], "directed": t.directed,
            "k1": res.k1, "k2": res.k2}


def write_report(res: StabilityResult, out: Path, common: dict | None = None,
                 attitude: dict | None = None, inputs: dict | None = None,
                 provenance: dict | None = None) -> dict:
    """Write report.md, report.html, report.json and the figures; return the JSON dict.

    ``inputs`` are what was asked for (``report.json`` key ``requested``); the report's
    ``inputs`` are what was analysed (:func:`analysed_inputs`). ``provenance`` (version,
    date, command: :func:`studies.output.provenance`) defaults to a call from Python.
    """
    from .output import provenance as made

    out.mkdir(parents=True, exist_ok=True)
    t = res.topology
    data = res.to_json()
    data["provenance"] = provenance or made(None)
    data["settling_statement"] = settling_text(res)
    gm = _gain_map(res)
    data["definition"] = A_HS_DEFINITION
    data["gain_map"] = {"condition": "k2^2 / k1 > bound (k1, k2 > 0)",
                        "bound": finite(float(gm["bound"])),
                        "region": _region_text(res, gm["bound"]),
                        "k1": gm["k1"].tolist(), "k2": gm["k2"].tolist(),
                        "boundary_k2": finite(gm["boundary_k2"]),
                        "max_real": gm["max_real"].tolist()}
    if common is not None:
        data["common_lyapunov"] = common
    if attitude is not None:
        data["attitude"] = {k: v for k, v in attitude.items() if not k.startswith("_")}
    data["inputs"] = analysed_inputs(res, inputs)
    data["requested"] = inputs or {}
    bad = _not_stable(res, common, attitude)
    data["all_stable"], data["not_stable"] = not bad, bad
    figs = {"poles.png": _poles_png(res), "gain_map.png": _gain_map_png(res, gm),
            "root_locus.png": _root_locus_png(res, gm)}
    if t.n <= PLOT_LIMIT:
        figs["topology.png"] = _topology_png(t)
    if attitude is not None:
        figs["attitude_switching.png"] = _attitude_png(attitude)
    for name, png in figs.items():
        _write(out / name, png)
    data["figures"] = list(figs)
    blocks = _blocks(res, data, common, attitude)
    _write(out / "report.json", json.dumps(finite(data), indent=1, allow_nan=False))
    _write(out / "report.md", _markdown(blocks))
    _write(out / "report.html", _html(blocks, figs, f"Stability report: {t.name}"))
    return data


def _region_text(res: StabilityResult, bound: float) -> str:
    t = res.topology
    if not res.G_condition_holds:
        return "empty: G violates Assumption 4, so no gains make A_HS Hurwitz."
    if bound == 0.0:
        return ("every k1 > 0, k2 > 0 (the spectrum of G is real and positive: "
                + ("an undirected connected pinned graph)." if not t.directed
                   else "a directed graph without complex eigenvalues)."))
    return (f"k2 > sqrt({bound:.4g} k1), i.e. k2^2 / k1 > {bound:.4g} "
            f"(max over mu of Im(mu)^2 / (Re(mu) |mu|^2)).")


def _gain_map(res: StabilityResult) -> dict:
    from hycosim.components.formation.stability import gain_bound

    b = gain_bound(res.eig_G)
    k1max = 3.0 * res.k1
    k2max = max(3.0 * res.k2, 1.5 * math.sqrt(b * k1max) if math.isfinite(b) else 0.0, 1.0)
    return gain_map(res.eig_G, np.linspace(k1max / 60, k1max, 60),
                    np.linspace(0.0, k2max, 61))


# -- text: blocks rendered as markdown and as HTML ---------------------------------------------
def _fmt(z: complex) -> str:
    real = abs(z.imag) < 5e-9 * max(1.0, abs(z))
    return f"{z.real:.4g}" if real else f"{z.real:.4g}{z.imag:+.4g}j"


def _blocks(res: StabilityResult, data: dict, common, attitude) -> list[tuple]:
    t = res.topology
    B: list[tuple] = [("h1", f"Stability report: topology `{t.name}`"),
                      ("p", f"**What A_HS is.** {A_HS_DEFINITION}"),
                      ("p", f"**Verdict.** {res.verdict}"),
                      ("p", f"**Slowest mode.** {describe_mode(res.slowest)}"
                            + (f"; it lives mostly on agents {', '.join(res.slowest_agents)}."
                               if res.slowest_agents else "."))]
    if data.get("settling_statement"):
        B.append(("p", f"**Settling.** {data['settling_statement']}"))
    if attitude:
        B.append(("p", (f"**Switched attitude loop ({attitude['scenario']}).** "
                       f"{attitude['statement']}")))
    if data["not_stable"]:
        B.append(("p", f"**Not stable:** {'; '.join(data['not_stable'])}."))
    rows = [("agents", t.n), ("ids", ", ".join(t.ids[:20]) + (" ..." if t.n > 20 else "")),
            ("leaders (ids)", ", ".join(t.leader_ids)),
            ("pinning gains of the leaders", ", ".join(f"{t.pinning[i]:g}" for i in t.leaders)),
            ("directed", t.directed), ("edges", t.n_edges()),
            ("k1, k2", f"{res.k1:g}, {res.k2:g}"),
            ("isolated agents", ", ".join(t.ids[i] for i in t.isolated()) or "none"),
            ("agents no leader reaches", ", ".join(t.ids[i] for i in t.unreached()) or "none"),
            ("Assumption 4 holds", res.G_condition_holds), ("A_HS Hurwitz", res.hurwitz),
            ("max Re eig(A_HS) (slowest decay)", f"{res.max_real_part:.6g} /s")]
    ly = data["lyapunov"]
    if ly:
        rows += [("eig(P) range", f"{ly['P_min_eig']:.6g} .. {ly['P_max_eig']:.6g}"),
                 ("residual of A'P + PA + I", f"{ly['residual']:.3g}"),
                 ("decay-rate bound 1/(2 max eig P)", f"{ly['decay_rate_bound']:.4g} /s")]
    elif not res.dense:
        rows.append(("Lyapunov matrix P", (f"not computed: {t.n} agents > {DENSE_LIMIT} (a dense "
                                          f"{2 * t.n} x {2 * t.n} Lyapunov solve); the poles "
                                          f"come from the spectrum of G")))
    if data["gain_condition"]:
        g = data["gain_condition"]
        rows.append(("k2^2/k1 vs bound", (f"{g['k2_sq_over_k1']:.4g} vs {res.gain_bound:.4g} "
                                         f"({'holds' if g['holds'] else 'VIOLATED'})")))
    B.append(("table", ["quantity", "value"], rows))
    B += [("h2", "Gain map"), ("p", (f"Stable region in the (k1, k2) plane: "
                                    f"{data['gain_map']['region']} The chosen gains are marked; "
                                    f"the shading is the Hurwitz test of A_HS on a grid.")),
          ("fig", "gain_map.png", "stable region of (k1, k2)"),
          ("fig", "root_locus.png", "root locus of A_HS over k2")]
    modes = res.modes[:20]
    B += [("h2", ("Modes (one per distinct eigenvalue mu of G; each pole pair solves "
                 "s^2 + k2 mu s + k1 mu = 0)")),
          ("table", ["mu", "mult.", "poles", "decay rate [1/s]", "time const. [s]",
                     "omega_n [rad/s]", "zeta"],
           [(_fmt(complex(*m["mu"])), m["multiplicity"],
             ", ".join(_fmt(complex(*p)) for p in m["poles"]), f"{m['decay_rate']:.4g}",
             f"{m['time_constant']:.4g}", f"{m['natural_frequency']:.4g}",
             f"{m['damping_ratio']:.4g}") for m in modes])]
    if len(res.modes) > 20:
        B.append(("p", (f"(the 20 slowest of {len(res.modes)} distinct modes; all are in "
                       f"report.json)")))
    B.append(("fig", "poles.png", "poles of A_HS"))
    if t.n <= PLOT_LIMIT:
        B.append(("fig", "topology.png", "the topology"))
    else:
        B.append(("p", f"(the graph is not drawn above {PLOT_LIMIT} agents)"))
    if res.dense and t.n <= 12:
        B += [("h2", "G = G^D - G^A + G^L"),
              ("code", "\n".join("  ".join(f"{v + 0.0:7.3f}" for v in row) for row in t.G))]
    if common is not None:
        B += [("h2", "Switching topologies (sensing range)"),
              ("p", (f"{common['subsets_checked']} edge subsets checked, {common['topologies']} "
                    f"keep Assumption 4; over those: {common['statement']}"))]
    if attitude:
        B += _attitude_blocks(attitude)
    inputs = ", ".join(f"{k} = {v}" for k, v in data["inputs"].items())
    prov = data["provenance"]
    B += [("h2", "Inputs"), ("p", f"Analysed: {inputs}."),
          ("p", ("Edges: a_ij > 0 when agent i takes information from agent j; in a directed "
                 "file an edge source -> target means the target hears the source.")),
          ("h2", "Made by"),
          ("p", (f"hycosim {prov['hycosim']}, {prov['date']}, Python {prov['python']} on "
                 f"{prov['platform']}. "
                 + (f"Reproduce with `{prov['command']}`." if prov["command"] else
                    "Made from Python (no command line).")))]
    return B


def _attitude_blocks(a: dict) -> list[tuple]:
    rho = a["spectral_radius"]
    rows = [(k, f"{v:.6f}", f"{a['time_constant_s'][k]:.4g}" if a["time_constant_s"][k]
             else "-") for k, v in rho.items()]
    B = [("h2", f"Switched attitude loop: scenario `{a['scenario']}`"),
         ("p", (f"Closed-loop matrices of both modes on the common state {a['state']} "
               f"Ts = {a['dt']} s, Np = {a['Np']}, Nc = {a['Nc']}, guard threshold eps = "
               f"{a['eps']} rad.")),
         ("table", ["mode", "spectral radius", "time constant -Ts/ln(rho) [s]"], rows),
         ("p", a["statement"]), ("p", a["structure"])]
    if a["certificate"]:
        c = a["certificate"]
        B.append(("p", (f"Certificate, checked by numpy eigenvalues independently of the "
                       f"solver: eig(P) in [{c['P_min_eig']:.4g}, {c['P_max_eig']:.4g}]; max "
                       f"eig(M_q' P M_q - P) / max eig(P) = "
                       f"{', '.join(f'{v:.3g}' for v in c['max_eig_difference_rel'])}.")))
    dl = a["dwell_lyapunov"]
    if dl.get("steps") is not None:
        B.append(("p", (f"For reference, the closed-form (more conservative) mode-Lyapunov "
                        f"dwell bound (Liberzon 2003, mu lambda^D < 1): D >= {dl['steps']} "
                        f"steps ({dl['reason']}); the "
                       f"Geromel-Colaneri (2006) LMI bound is used when no common function "
                       f"exists.")))
    B.append(("table", ["setting", "hysteresis [rad]", "dwell [s]", "dwell [steps]",
                        "covered"],
              [(s["setting"], s["hysteresis_rad"], s["dwell_s"], s["dwell_steps"],
                "yes" if s["covered"] else "NO") for s in a["settings"]]))
    B += [("p", a["hysteresis_note"]), ("p", a["scope"]), ("p", a["variants"]),
          ("fig", "attitude_switching.png", "V along switching sequences")]
    return B


def _render(blocks: list[tuple], figs: dict[str, bytes] | None = None) -> list:
    """The report's blocks for :mod:`studies.report_render` (``("h1", text)``, ``("h2",
    text)``, ``("p", text)``, ``("code", text)``, ``("table", header, rows)``, ``("fig",
    file, caption)``)."""
    from .report_render import Code, Figure, Heading, Para, Table

    out: list = []
    for b in blocks:
        kind = b[0]
        if kind in ("h1", "h2"):
            out.append(Heading(b[1], int(kind[1])))
        elif kind == "p":
            out.append(Para(b[1]))
        elif kind == "code":
            out.append(Code(b[1]))
        elif kind == "table":
            out.append(Table(b[1], b[2]))
        elif kind == "fig":
            out.append(Figure(b[1], b[2], None if figs is None else figs[b[1]]))
    return out


def _markdown(blocks: list[tuple]) -> str:
    from .report_render import markdown

    return markdown(_render(blocks))


def _html(blocks: list[tuple], figs: dict[str, bytes], title: str) -> str:
    from .report_render import html

    return html(_render(blocks, figs), title)


# -- figures -----------------------------------------------------------------------------------
def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _png(fig) -> bytes:
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    _plt().close(fig)
    return buf.getvalue()


def _poles_png(res: StabilityResult) -> bytes:
    """All poles, and a zoom on the slowest ones near the imaginary axis; a pole of
    multiplicity k is labelled x k (per axis)."""
    from matplotlib.ticker import MaxNLocator

    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.3))
    pts: dict[tuple, int] = {}
    for m in res.modes:
        for p in m["poles"]:
            key = (round(p[0], 6), round(p[1], 6))
            pts[key] = pts.get(key, 0) + m["multiplicity"]
    z = np.array([complex(*k) for k in pts])
    mult = np.array(list(pts.values()))
    slow = res.max_real_part
    for ax, zoom in zip(axes, (False, True), strict=True):
        ax.axvline(0.0, color="k", lw=0.8)
        ax.axhline(0.0, color="k", lw=0.5)
        sel = np.ones(z.size, bool)
        if zoom:
            width = max(4.0 * abs(slow), 1e-3)
            sel = z.real >= slow - width
            ax.set_xlim(slow - width, max(0.25 * width, slow + 0.25 * width))
            ims = np.abs(z[sel].imag)
            ax.set_ylim(-1.2 * max(ims.max(), 0.1), 1.2 * max(ims.max(), 0.1))
        ax.scatter(z[sel].real, z[sel].imag, marker="x", s=50, color="C3",
                   label="poles of A_HS")
        for zz, k in zip(z[sel], mult[sel], strict=True):
            if k > 1 and (zoom or sel.sum() <= 40):
                ax.annotate(f"x{k}", (zz.real, zz.imag), textcoords="offset points",
                            xytext=(4, 4), fontsize=7)
        ax.xaxis.set_major_locator(MaxNLocator(5))
        ax.ticklabel_format(axis="x", style="sci", scilimits=(-3, 4))
        ax.axvline(slow, color="C0", ls="--", lw=1,
                   label=f"max Re = {slow:.4g} /s "
                         f"({'slowest decay' if slow < 0 else 'NOT decaying'})")
        ax.set_xlabel("Re(s) [1/s]")
        ax.set_ylabel("Im(s) [rad/s]")
        ax.grid(alpha=0.3)
        ax.set_title("zoom on the slowest poles" if zoom else "all poles (per axis)",
                     fontsize=10)
    axes[0].legend(loc="best", fontsize=8)
    fig.suptitle(f"A_HS poles, topology '{res.topology.name}', k1={res.k1:g}, k2={res.k2:g}",
                 fontsize=11)
    fig.tight_layout()
    return _png(fig)


def _gain_map_png(res: StabilityResult, gm: dict) -> bytes:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 4.5))
    K1, K2 = np.meshgrid(gm["k1"], gm["k2"])
    stable = gm["max_real"] < -1e-9
    ax.contourf(K1, K2, stable.astype(float), levels=[-0.5, 0.5, 1.5],
                colors=["#f4c7c3", "#cfe8cf"])
    ax.plot([], [], "s", color="#cfe8cf", label="Hurwitz on the grid (stable)")
    ax.plot([], [], "s", color="#f4c7c3", label="not Hurwitz")
    if math.isfinite(gm["bound"]) and gm["bound"] > 0:
        ax.plot(gm["k1"], gm["boundary_k2"], "k-", lw=1.5,
                label=f"boundary k2 = sqrt({gm['bound']:.3g} k1)")
    ax.plot([res.k1], [res.k2], "o", ms=9, mfc="C3" if not res.hurwitz else "C0", mec="k",
            label=f"chosen k1={res.k1:g}, k2={res.k2:g}")
    ax.set_xlabel("k1 (position gain)")
    ax.set_ylabel("k2 (velocity gain)")
    ax.set_xlim(0, gm["k1"][-1])
    ax.set_ylim(0, gm["k2"][-1])
    ax.set_title(f"Stable gains, topology '{res.topology.name}'", fontsize=10)
    ax.legend(loc="lower right", fontsize=8, framealpha=0.9)
    fig.tight_layout()
    return _png(fig)


def _root_locus_png(res: StabilityResult, gm: dict) -> bytes:
    plt = _plt()
    k2s = np.linspace(0.0, gm["k2"][-1], 200)
    rl = root_locus(res.eig_G, res.k1, k2s)  # (k2, mu, 2)
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    ax.axvline(0.0, color="k", lw=0.8)
    ax.axhline(0.0, color="k", lw=0.5)
    cval = np.repeat(k2s, rl.shape[1] * 2)
    sc = ax.scatter(rl.real.ravel(), rl.imag.ravel(), c=cval, s=3, cmap="viridis")
    fig.colorbar(sc, ax=ax, label="k2")
    now = np.array([complex(*p) for m in res.modes for p in m["poles"]])
    ax.scatter(now.real, now.imag, marker="x", s=60, color="C3",
               label=f"chosen k2 = {res.k2:g}", zorder=3)
    ax.set_xlabel("Re(s) [1/s]")
    ax.set_ylabel("Im(s) [rad/s]")
    ax.set_title(f"Root locus of A_HS over k2 (k1 = {res.k1:g}), topology "
                 f"'{res.topology.name}'", fontsize=10)
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return _png(fig)


def _topology_png(t: Topology) -> bytes:
    return _png(topology_figure(t))


def topology_figure(t: Topology):
    """The graph with the file's node ids, leaders in red and edge weights (a Figure)."""
    import networkx as nx
    from matplotlib.lines import Line2D

    plt = _plt()
    g = t.to_networkx()
    fig, ax = plt.subplots(figsize=(6, 5))
    pos = nx.circular_layout(g) if t.n <= 12 or t.name == "ring" else nx.spring_layout(g, seed=1)
    colors = ["C3" if t.pinning[i] > 0 else "C0" for i in range(t.n)]
    size = 250 + 90 * max(len(v) for v in t.ids)  # room for the longest id
    nx.draw_networkx_nodes(g, pos, ax=ax, node_color=colors, node_size=size)
    nx.draw_networkx_labels(g, pos, {i: t.ids[i] for i in range(t.n)}, ax=ax,
                            font_color="white", font_size=8)
    nx.draw_networkx_edges(g, pos, ax=ax, arrows=True, arrowsize=14 if t.directed else 1,
                           arrowstyle="-|>" if t.directed else "-", node_size=size,
                           connectionstyle="arc3,rad=0.08" if t.directed else "arc3")
    if t.n_edges() <= 80:
        w = {(u, v): f"{d['weight']:g}" for u, v, d in g.edges(data=True)}
        nx.draw_networkx_edge_labels(g, pos, w, ax=ax, font_size=7)
    arrow = ", arrows: information flow" if t.directed else ""
    ax.set_title(f"topology '{t.name}': leaders {', '.join(t.leader_ids)}; edge labels: "
                 f"weights a_ij{arrow}", fontsize=9)
    ax.legend(handles=[Line2D([], [], marker="o", ls="", color="C3", label="leader"),
                       Line2D([], [], marker="o", ls="", color="C0", label="follower")],
              loc="best", fontsize=8)
    ax.axis("off")
    fig.tight_layout()
    return fig


def _attitude_png(a: dict) -> bytes:
    """V(s) = s' P s along each mode alone, switching every step and at random, from one
    random initial state off the reset manifold (z != x: a deviation as a disturbance
    leaves it); P is the common function (with its guaranteed decrease), else mode 1's own."""
    from scipy.linalg import solve_discrete_lyapunov

    plt = _plt()
    modes = a["_modes"]
    Ms = list(modes.M.values())
    names = modes.names
    common = a["P"] is not None
    P = np.asarray(a["P"]) if common else \
        solve_discrete_lyapunov(Ms[0].T, np.eye(Ms[0].shape[0]))
    rng = np.random.default_rng(0)
    s0 = rng.normal(size=Ms[0].shape[0])
    K = round(1.5 / a["dt"])
    seqs = {f"{names[0]} only": [0] * K, f"{names[1]} only": [1] * K,
            "switch every step": [k % 2 for k in range(K)],
            "random switching": list(rng.integers(0, 2, K))}
    fig, ax = plt.subplots(figsize=(6.5, 4.3))
    t = np.arange(K + 1) * a["dt"]
    for (label, seq), ls in zip(seqs.items(), ("-", "--", "-.", ":"), strict=False):  # <= 4 styles
        s, V = s0.copy(), [s0 @ P @ s0]
        for q in seq:
            s = Ms[q] @ s
            V.append(s @ P @ s)
        ax.semilogy(t, np.maximum(V, 1e-300), ls, lw=1.6, label=label)
    if common:
        c = max(a["certificate"]["contraction_per_step"])
        ax.semilogy(t, (s0 @ P @ s0) * c ** np.arange(K + 1), "k:", lw=1,
                    label=f"guaranteed: V0 x {c:.5f}^k")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("V = s' P s")
    which = "common P" if common else f"P of {names[0]} alone"
    ax.set_title(f"Switched attitude loop '{a['scenario']}': V along switching sequences "
                 f"({which})", fontsize=9)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    return _png(fig)
