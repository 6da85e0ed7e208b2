"""A run's summary and metrics: tracking errors, control effort, bound activity,
the control report (who kept control, DESIGN D16), the switches and the tube.

:func:`summarize` makes the ``summary.json`` of a run from its trace;
:func:`formation_metrics` is its ``metrics`` (a new metric is one more entry of
its dict, vectorised over the agents a block at a time as the others are).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from hycosim.automaton import Trace

if TYPE_CHECKING:
    from .builder import RunInfo
    from .scenario import Scenario

__all__ = ["ATTITUDE_ERROR_LIMIT_RAD", "LOSS_KINDS", "POSITION_ERROR_LIMIT_M",
           "control_report", "disturbance_onset", "fleet_metrics", "formation_metrics",
           "json_floats",
           "loss_summary", "run_status", "summarize", "summarize_batch", "yaw_rate_limit"]

#: Attitude error (any axis, wrapped to [-pi, pi)) beyond which an agent has lost control:
#: 20 deg. Every controlled built-in run stays below 0.016 rad (~1 deg), so this is 20 times
#: the worst seen, and the attitude controllers' linear hover model (Assumption 1) still
#: holds to 2 % there (sin x / x at 20 deg); beyond it the design assumptions are gone.
ATTITUDE_ERROR_LIMIT_RAD = float(np.radians(20.0))

#: Distance (m) of an agent from its slot (reference + offset) beyond which it is out of
#: the formation, the default of the scenario key ``formation.slot_error_limit``: 5 m, ten
#: times the largest slot error of the built-in runs (0.52 m, the healthy agents of
#: paper-fault) and more than the formation's spacing (1.4-2 m). A formation loss, not a
#: vehicle loss: the vehicle may fly well.
POSITION_ERROR_LIMIT_M = 5.0

#: The kinds of loss and the criteria of each (see :func:`control_report`).
LOSS_KINDS = {"vehicle": ("non-finite state", "attitude error", "yaw rate"),
              "formation": ("distance from slot",)}


def _tube_report(info) -> dict | None:
    """The mRPI set and the tightening of the tube (all agents share the design)."""
    tube = info.tube
    if tube is None:
        return None
    Z = tube.Z
    return {"s": Z.s, "alpha": Z.alpha, "eps": Z.eps, "Z_box_half_widths": Z.box().tolist(),
            "input_margin_Nm": np.atleast_1d(tube.kz).tolist(),
            "rate_margin_Nm": np.atleast_1d(tube.kdz).tolist(),
            "w_bar": tube.w_bar.tolist()}


def _worst_case_report(sc: Scenario, info: RunInfo) -> dict | None:
    """W's worst case (``disturbance.vertex``): its vertex and switching frequency."""
    if not sc.disturbance.vertex:
        return None
    from .builder import vertex_frequencies

    return {"amplitude_rad_per_s2": list(sc.disturbance.tube_noise_bound),
            "frequency_Hz": vertex_frequencies(sc, info.params).tolist(),
            "start_s": sc.disturbance.vertex_start}


def summarize(sc: Scenario, trace: Trace, info: RunInfo, wall: float) -> dict:
    """The run summary: status, control per agent, warnings, metrics, switches, solver.

    ``status`` is ``"ok"``, ``"lost-control"`` or ``"lost-formation"`` here
    (:func:`simulate_scenario` sets ``"failed"`` and ``"interrupted"``); ``metrics`` is
    None for a trace of fewer than two samples.
    """
    with np.errstate(all="ignore"):  # a diverged run has inf metrics: they become null
        control = control_report(trace, info)
        metrics = formation_metrics(sc, trace, info) if len(trace.t) >= 2 else None
    names = {c.name: i for i, c in enumerate(info.controllers)}
    switches = [{"agent": j.instance if info.layout == "fleet" else names[j.block],
                 "t": round(j.t, 10), "from": j.source, "to": j.target}
                for j in trace.jumps if j.block in names]
    return _summary(sc, trace, info, control, metrics, switches,
                    _tube_time(trace["mode"], trace, sc.dt), wall)


def summarize_batch(scs: list, trace: Trace, infos: list, info: RunInfo, wall: float
                    ) -> list[dict]:
    """:func:`summarize` of every copy of a batch (seeds, tuning groups) from the batch's
    fleet trace, without a trace per copy: the control report and the metrics computed
    once over the whole fleet (:func:`fleet_metrics`), then split. ``scs`` and ``infos``
    are each copy's scenario and :class:`~studies.builder.RunInfo` (its rows), ``info``
    the batch's; each summary is the one :func:`summarize` gives the copy's own trace."""
    C = len(scs)
    N = trace.signals["state"].shape[1]
    n = N // C
    with np.errstate(all="ignore"):
        control = control_report(trace, info)
        metrics = fleet_metrics(scs[0], trace, info, C) if len(trace.t) >= 2 else [None] * C
    names = {c.name for c in info.controllers}
    jumps: list[list[dict]] = [[] for _ in range(C)]
    for j in trace.jumps:
        if j.block in names and j.instance is not None:
            jumps[j.instance // n].append({"agent": j.instance % n, "t": round(j.t, 10),
                                           "from": j.source, "to": j.target})
    mode = trace.modes.get("ctrl")
    K = len(trace.t)
    mode = np.full((K, N), -1.0) if mode is None else mode
    tube = _tube_time(mode, trace, scs[0].dt)
    out = []
    for k in range(C):
        rows = slice(k * n, (k + 1) * n)
        ctl = [{**c, "agent": c["agent"] - k * n} for c in control[rows]]
        out.append(_summary(scs[k], trace, infos[k], ctl, metrics[k], jumps[k], tube[rows],
                            wall))
    return out


def _tube_time(mode: np.ndarray, trace: Trace, dt: float) -> list:
    """Seconds each agent spent in TUBE (mode 1), from the (K, n) modes."""
    every = int(trace.meta.get("record_every", 1))
    # each sample but the last stands for the `every` steps up to the next one
    return json_floats(np.sum((mode[:-1] == 1) * np.diff(trace.t)[:, None], axis=0)
                       if every > 1 else np.count_nonzero(mode[:-1] == 1, axis=0) * dt)


def _summary(sc: Scenario, trace: Trace, info: RunInfo, control: list, metrics, switches,
             tube_time, wall: float) -> dict:
    """The summary of one run from its parts (trace: its times and meta only)."""
    n, dt = sc.formation.agents, sc.dt
    loss = loss_summary(control)
    every = int(trace.meta.get("record_every", 1))
    from .builder import solver_counts
    tb, db = info.torque_bounds, info.dtorque_bounds
    plant = sc.plant.kind if sc.plant.kind == "python" else \
        f"fmu:{Path(sc.plant.fmu).name or 'quadrotor-fmi%d.fmu' % sc.plant.fmu_version}"
    return {"scenario": sc.name, "controller": info.controller, "plant": plant,
            "status": run_status(loss), "loss": loss,
            "t_reached": float(trace.t[-1]) if len(trace.t) else None, "error": None,
            "control": control, "warnings": _warnings(sc, trace, info),
            "seed": sc.seed, "agents": n, "dt": dt, "duration_s": sc.duration,
            "steps": int(round((trace.t[-1] - trace.t[0]) / dt)) if len(trace.t) else 0,
            "wall_time_s": wall,
            "bounds": {"torque_Nm": tb.tolist(), "dtorque_Nm": db.tolist(),
                       # the MPC family's state bounds, |angle| then |rate| error (0: none)
                       "attitude_error": list(sc.controller.angle_bound)
                       + list(sc.controller.rate_bound)},
            "metrics": metrics,
            "switches": switches, "time_in_tube_s": tube_time,
            "topologies": info.law.log.summary() if info.law is not None else [],
            "tube": _tube_report(info),
            "worst_case": _worst_case_report(sc, info),
            "layout": info.layout,
            "recording": {"every": every, "dtype": trace.meta.get("record_dtype", "float64"),
                          "samples": len(trace.t)},
            "solver": solver_counts(info.controllers, info.rows)}


def json_floats(a) -> list:
    """``a.tolist()`` with every non-finite number None (strict JSON), in one pass."""
    a = np.asarray(a, dtype=float)
    bad = ~np.isfinite(a)
    if not bad.any():
        return a.tolist()
    o = a.astype(object)
    o[bad] = None
    return o.tolist()


def _sumsq(v: np.ndarray) -> np.ndarray:
    """Sum of squares over the last (short) axis: einsum, as numpy's reductions over an
    axis of 3 cost some ten times more."""
    return np.einsum("...c,...c->...", v, v)


def _all_last(mask: np.ndarray) -> np.ndarray:
    """``mask.all(axis=-1)`` for a short last axis, as element-wise ands."""
    out = mask[..., 0].copy()
    for c in range(1, mask.shape[-1]):
        out &= mask[..., c]
    return out


def _any_last(mask: np.ndarray) -> np.ndarray:
    """``mask.any(axis=-1)`` for a short last axis, as element-wise ors."""
    out = mask[..., 0].copy()
    for c in range(1, mask.shape[-1]):
        out |= mask[..., c]
    return out


def formation_metrics(sc: Scenario, trace: Trace, info: RunInfo) -> dict:
    """The run's metrics, over the (K, N, k) fleet signals, a chunk of samples at a time
    (every agent and pair at once): vectorised, with temporaries of a chunk's size, not
    the trace's, and each signal read once (see :func:`fleet_metrics`)."""
    return fleet_metrics(sc, trace, info, 1)[0]


#: Numbers in a pass's temporaries: (rows, width, 3) of about 2 MB, which malloc reuses;
#: of 32 MB each would be a fresh mmap, whose first touch (page faults) costs more than the
#: arithmetic.
CHUNK_NUMBERS = 2 ** 18
#: The most pair distances (samples x pairs) a summary keeps between its two passes.
KEEP_NUMBERS = 2 ** 22


def _row_step(width: int) -> int:
    """Samples per chunk of a pass over the trace, ``width`` agents (or pairs) wide."""
    return max(1, CHUNK_NUMBERS // max(1, width * 3))


def _add_rows(acc: np.ndarray | None, v: np.ndarray) -> np.ndarray:
    """``acc`` plus the sum of ``v``'s rows (``acc`` added to the first row, then numpy's
    reduction over the rows; ``v`` is changed). numpy adds a C-ordered array's rows one
    after the other, so a sum carried over its chunks is its sum over the whole axis."""
    if len(v) == 0:
        return acc if acc is not None else np.zeros(v.shape[1:])
    if acc is not None:
        v[0] += acc
    return np.add.reduce(v, axis=0)


def _by_agent(x: np.ndarray) -> np.ndarray:
    """The positions of a chunk of samples ``x`` (rows, N, k) as a C-ordered (N, rows, 3):
    each agent's samples in one block, which an index of agents copies whole."""
    return np.ascontiguousarray(x[:, :, :3].transpose(1, 0, 2))


def _pair_diff(pos: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """``x[:, i, :3] - x[:, j, :3]`` as (rows, pairs, 3) from :func:`_by_agent`'s ``pos``,
    laid out in memory as numpy lays out that index's result (pairs outermost), so that
    the sums over it are the same; gathered by whole blocks (a third faster)."""
    return (pos[i] - pos[j]).transpose(1, 0, 2)


class _Sums:
    """Sums over the samples, per agent (or pair), carried from chunk to chunk."""

    def __init__(self):
        self.s: dict[str, np.ndarray] = {}

    def add(self, key: str, v: np.ndarray) -> None:
        self.s[key] = _add_rows(self.s.get(key), v)

    def __getitem__(self, key: str) -> np.ndarray:
        return self.s[key]


def fleet_metrics(sc: Scenario, trace: Trace, info: RunInfo, copies: int) -> list[dict]:
    """:func:`formation_metrics` of each of ``copies`` independent copies of a formation
    in one fleet trace (a batch of seeds or of tuning groups: copy ``c`` holds agents
    ``c n .. (c + 1) n - 1``, ``info`` the batch's tiled offsets and block-diagonal
    graph), computed over the whole fleet at once: each copy's metrics are those of its
    own run (per agent the same arithmetic; a copy's sums over its agents and pairs in
    another order, to rounding).

    One pass over the samples in chunks (each signal read once, every metric carried
    over the chunks; a second pass over the positions for the spread of the pair
    distances, whose mean the first gives): a trace streamed to a file
    (:class:`~automaton.trace_stream.StoredArray`) is read chunk by chunk, each piece
    once, and gives the metrics of the same trace in memory exactly (the same chunks and
    arithmetic). A sum over the samples is carried from chunk to chunk: bit for bit
    numpy's sum over the whole axis where numpy adds row after row (the per-agent sums),
    to rounding where it sums pairwise (the pairs' sums; their arrays are laid out pairs
    outermost); a trace of one chunk gets numpy's sums of the whole axis."""
    off, topo = np.asarray(info.offsets, dtype=float), info.topology
    r = np.asarray(trace["reference"])[:, :3]
    X, A, T = trace["state"], trace["attitude_ref"], trace["torque_cmd"]
    K, N = X.shape[:2]
    n = N // copies
    onset = disturbance_onset(sc)
    after = np.asarray(trace.t) >= onset - 1e-9
    # None: the run ends before the disturbance, nothing after the onset
    late = after if after.any() else None
    tb, db = info.torque_bounds, info.dtorque_bounds
    from .controllers import architecture

    rate_bound = architecture(info.controller).rate_bound
    # a thinned trace (record_every > 1) has no step-to-step differences: no rate metrics
    rates = int(trace.meta.get("record_every", 1)) == 1
    # the MPC family's state bounds (controller.angle_bound, rate_bound; 0 = none)
    c = sc.controller
    bounds = np.array(list(c.angle_bound) + list(c.rate_bound), dtype=float)
    xb = np.where(bounds > 0, bounds, np.inf) if bounds.any() else None
    I, J = topo.edge_pairs()
    I, J = np.asarray(I, dtype=np.int64), np.asarray(J, dtype=np.int64)
    d_off = off[I] - off[J]
    P = len(I)
    S = _Sums()
    max_tau, max_dtau = np.full((N, 3), -np.inf), np.full((N, 3), -np.inf)
    # per agent: samples with a violated, an active bound, a left state bound
    viol, active, state_viol = (np.zeros(N, dtype=np.int64) for _ in range(3))
    rows = _row_step(N)
    pstep = _row_step(1) // rows or 1  # pairs per block of a chunk: the same temporaries
    # the pair distances kept for their spread's pass where they are few (else computed
    # again there): 24 MB at 1024 agents x 30 s
    keep = K * P <= KEEP_NUMBERS
    dists: dict[tuple[int, int], np.ndarray] = {}
    for a in range(0, K, rows):
        z = min(K, a + rows)
        lo = max(0, a - 1)  # the sample before the chunk too: its differences
        p = a - lo
        Xc, Ac, Tc = X[lo:z], A[lo:z], T[lo:z]
        x, ac, tau = Xc[p:], Ac[p:], Tc[p:]
        e2 = _sumsq(x[:, :, :3] - r[a:z, None] - off)  # (rows, N)
        a2 = _sumsq(x[:, :, 6:9] - ac)
        if late is not None:
            lt = late[a:z]
            S.add("pos_late", e2[lt])
            S.add("att_late", a2[lt])
        S.add("pos", e2)
        S.add("att", a2)
        # The hard bounds constrain the controller's input (the commanded torque); with a
        # rotor fault the applied torque (torque) differs from it on purpose.
        dtau = np.diff(Tc, axis=0)  # the differences ending in this chunk's samples
        atau, adtau = np.abs(tau), np.abs(dtau)
        np.maximum(max_tau, atau.max(axis=0), out=max_tau)  # (NaN stays)
        if len(dtau):
            np.maximum(max_dtau, adtau.max(axis=0), out=max_dtau)
        # control effort: RMS of the commanded torque and of its rate (N m/s), all axes
        S.add("tau", _sumsq(tau))
        S.add("dtau", _sumsq(dtau / sc.dt))
        viol += np.count_nonzero(_any_last(atau > tb + 1e-9), axis=0)
        # a bound is active where the command sits on it (to 1e-6 of the bound); from the
        # second sample on
        on = _any_last(atau[1 - p:] >= tb * (1 - 1e-6))
        if rate_bound and rates:
            viol += np.count_nonzero(_any_last(adtau > db + 1e-9), axis=0)
            on |= _any_last(adtau >= db * (1 - 1e-6))
        active += np.count_nonzero(on, axis=0)
        if xb is not None and rates:  # xi as the controller saw it (AttitudeError's)
            e = x[:, :, 6:9] - ac
            e[..., 2] = (e[..., 2] + np.pi) % (2 * np.pi) - np.pi
            de = Xc[1:, :, 9:12] - np.diff(Ac, axis=0) / sc.dt
            state_viol += np.count_nonzero(_any_last(np.abs(e[1 - p:]) > xb[:3] + 1e-9) |
                                           _any_last(np.abs(de) > xb[3:] + 1e-9), axis=0)
        # per pair: its slot error and its distance summed over the samples
        pos = _by_agent(x)
        for q in range(0, P, pstep):
            D = _pair_diff(pos, I[q:q + pstep], J[q:q + pstep])
            S.add(f"ferr{q}", _sumsq(D - d_off[q:q + pstep]))  # slot errors
            dist = np.sqrt(_sumsq(D))
            if keep:  # (the sum below changes its first row)
                dists[a, q] = dist.copy(order="K")  # (its layout: the same sums)
            S.add(f"dist{q}", dist)
        del Xc, Ac, Tc, x, ac, tau, pos
    # the pair distances' spread about their mean (np.std's arithmetic), a second pass
    for a in range(0, K, rows):
        again = None if keep else _by_agent(X[a:min(K, a + rows)])
        for q in range(0, P, pstep):
            dist = dists.pop((a, q)) if again is None else \
                np.sqrt(_sumsq(_pair_diff(again, I[q:q + pstep], J[q:q + pstep])))
            dev = dist - S[f"dist{q}"] / K
            S.add(f"var{q}", np.multiply(dev, dev, out=dev))
        del again
    blocks = range(0, P, pstep)
    ferr2 = np.concatenate([S[f"ferr{q}"] for q in blocks]) if P else np.zeros(0)
    mean_d = np.concatenate([S[f"dist{q}"] / K for q in blocks]) if P else np.zeros(0)
    std_d = np.concatenate([np.sqrt(S[f"var{q}"] / K) for q in blocks]) if P else np.zeros(0)
    cvs = std_d / mean_d
    out = {"pos": np.sqrt(S["pos"] / K), "att": np.sqrt(S["att"] / K),
           "tau": np.sqrt(S["tau"] / K), "dtau": np.sqrt(S["dtau"] / (K - 1))}
    if late is not None:
        nl = int(np.count_nonzero(late))
        out["pos_late"] = np.sqrt(S["pos_late"] / nl)
        out["att_late"] = np.sqrt(S["att_late"] / nl)
    copy_of = I // n
    res = []
    for k in range(copies):
        rows_k, pairs = slice(k * n, (k + 1) * n), copy_of == k
        npairs = int(np.count_nonzero(pairs))
        act = int(active[rows_k].sum())
        res.append({
            "rms_position_error_m": json_floats(out["pos"][rows_k]),
            "rms_attitude_error_rad": json_floats(out["att"][rows_k]),
            "max_abs_torque_Nm": json_floats(max_tau[rows_k]),
            "max_abs_dtorque_Nm": json_floats(max_dtau[rows_k]) if rates else None,
            "constraint_violations": int(viol[rows_k].sum()), "active_bound_steps": act,
            # agent-steps with a command on a bound, of all agent-steps after the first
            "active_bound_share": act / max(1, (K - 1) * n),
            # agent-steps whose attitude error left the state bounds (0 without bounds;
            # null for a thinned trace, which has no rates)
            "state_constraint_violations": int(state_viol[rows_k].sum()) if rates else None,
            "rms_torque_Nm": json_floats(out["tau"][rows_k]),
            "rms_torque_rate_Nm_per_s": json_floats(out["dtau"][rows_k]) if rates else None,
            "disturbance_onset_s": onset,
            "rms_position_error_after_onset_m": None if late is None else
            json_floats(out["pos_late"][rows_k]),
            "rms_attitude_error_after_onset_rad": None if late is None else
            json_floats(out["att_late"][rows_k]),
            "formation_rms_error_m": float(np.sqrt(float(np.sum(ferr2[pairs])) / (K * npairs))),
            "inter_agent_distance_cv": float(np.max(cvs[pairs]))})
    return res


def disturbance_onset(sc: Scenario) -> float:
    """When the first disturbance or fault of ``sc`` starts (s); 0 without any."""
    d = sc.disturbance
    starts = [getattr(d, f"{k}_start") for k, v in (("noise", d.noise_sigma),
                                                    ("constant", d.constant),
                                                    ("sine", d.sine_amplitude),
                                                    ("vertex", [d.vertex])) if any(v)]
    starts += [f.t_start for f in sc.fault if f.eta < 1.0]
    return float(min(starts, default=0.0))


def yaw_rate_limit(info: RunInfo) -> float:
    """The yaw rate (rad/s) from which even the full yaw torque bound cannot stop the yaw
    within :data:`ATTITUDE_ERROR_LIMIT_RAD`: sqrt(2 (tau_z,max / Izz) limit); above it the
    yaw has run away. 0.74 rad/s for the x500 (healthy built-in runs stay below 0.01)."""
    return float(np.sqrt(2.0 * info.torque_bounds[2] / info.params.Izz
                         * ATTITUDE_ERROR_LIMIT_RAD))


def control_report(trace: Trace, info: RunInfo) -> list[dict]:
    """Per agent: whether control was kept (DESIGN D16) and, if not, when and why.

    Two kinds of loss, each at its first sample past its bound: ``vehicle`` - the
    state is non-finite, the attitude error exceeds :data:`ATTITUDE_ERROR_LIMIT_RAD`
    or the yaw rate exceeds :func:`yaw_rate_limit`; ``formation`` - the distance from
    the slot exceeds ``info.slot_error_limit`` (the scenario key
    ``formation.slot_error_limit``, default :data:`POSITION_ERROR_LIMIT_M`).

    The criteria are evaluated over the (K, N, k) fleet signals a chunk of samples at a
    time, every agent at once (vectorised; a streamed trace is read once, chunk by
    chunk); only the agents that lost control get a Python step.

    Returns
    -------
    list of dict, one per agent
        ``agent``; ``kept`` (neither kind of loss), ``lost_at_s`` and ``reason`` (the
        first loss of either kind); ``vehicle`` and ``formation``: None while kept,
        else ``{"t", "reason", "threshold", "unit"}`` of that kind's first loss.
    """
    off = np.asarray(info.offsets, dtype=float)
    n = len(off)
    X, A = _fleet_signal(trace, "state", n), _fleet_signal(trace, "attitude_ref", n)
    r = np.asarray(trace["reference"])[:, :3]
    yaw_max = yaw_rate_limit(info)
    slot_max = float(info.slot_error_limit)
    # (kind, criterion, bound, unit); the attitude error per axis, so the reason names the
    # axis that was lost
    tests = (("vehicle", "non-finite state", None, ""),
             ("vehicle", "attitude error (roll)", ATTITUDE_ERROR_LIMIT_RAD, "rad"),
             ("vehicle", "attitude error (pitch)", ATTITUDE_ERROR_LIMIT_RAD, "rad"),
             ("vehicle", "attitude error (yaw)", ATTITUDE_ERROR_LIMIT_RAD, "rad"),
             ("vehicle", "yaw rate", yaw_max, "rad/s"),
             ("formation", "distance from slot", slot_max, "m"))
    K = X.shape[0]
    first = np.full((n, len(tests)), -1, dtype=np.int64)  # first sample past the bound
    value = np.zeros((n, len(tests)))  # the value there
    cols = np.arange(n)
    # in chunks of samples (each read once), every agent at a time
    rows = _row_step(n)
    for a in range(0, K, rows):
        z = min(K, a + rows)
        x = X[a:z]
        d = x[..., 6:9] - A[a:z]
        e = np.abs(d)  # (rows, n, 3), wrapped to [0, pi] where it is larger (rare)
        wrap = e > np.pi
        if wrap.any():
            e[wrap] = np.abs((d[wrap] + np.pi) % (2 * np.pi) - np.pi)
        vals = (None, e[..., 0], e[..., 1], e[..., 2], np.abs(x[..., 11]),
                np.sqrt(_sumsq(x[..., :3] - r[a:z, None] - off)))
        for c, ((_, _, bound, _), val) in enumerate(zip(tests, vals, strict=True)):
            bad = ~_all_last(np.isfinite(x)) if val is None else val > bound
            hit = bad.any(axis=0) & (first[:, c] < 0)  # a first hit in this chunk
            if hit.any():
                k = np.argmax(bad, axis=0)[hit]
                first[hit, c] = a + k
                if val is not None:
                    value[hit, c] = val[k, cols[hit]]
        del x
    t = trace.t
    out: list[dict[str, Any]] = [{"agent": i, "kept": True, "lost_at_s": None, "reason": None,
                                  "vehicle": None, "formation": None} for i in range(n)]
    for i in np.flatnonzero((first >= 0).any(axis=1)).tolist():
        rec = out[i]
        events = []
        for kind in LOSS_KINDS:
            hits = [(int(first[i, c]), name if bound is None else
                     f"{name} {value[i, c]:.5g} > {bound:.5g} {unit}", bound, unit)
                    for c, (knd, name, bound, unit) in enumerate(tests)
                    if knd == kind and first[i, c] >= 0]
            if not hits:
                continue
            k = min(h[0] for h in hits)
            why = ", ".join(h[1] for h in hits if h[0] == k)
            bound, unit = next((h[2], h[3]) for h in hits if h[0] == k)
            rec[kind] = {"t": float(t[k]), "reason": why, "threshold": bound, "unit": unit}
            events.append((k, why))
        k = min(ev[0] for ev in events)
        rec.update(kept=False, lost_at_s=float(t[k]),
                   reason=", ".join(w for kk, w in events if kk == k))
    return out


def _fleet_signal(trace: Trace, name: str, n: int) -> np.ndarray:
    """Signal ``name`` of ``n`` agents as (K, n, k): the fleet signal, or the per-agent
    signals ``agent{i}.name`` stacked."""
    v = trace.signals.get(name)
    if v is not None and v.ndim == 3 and v.shape[1] == n:
        return v
    return np.stack([trace[f"agent{i}.{name}"] for i in range(n)], axis=1)


def loss_summary(control: list[dict]) -> dict:
    """The losses of :func:`control_report` by kind: ``{"vehicle": [...], "formation":
    [...]}``, each entry ``{"agent", "t", "reason", "threshold", "unit"}``."""
    return {kind: [{"agent": c["agent"], **c[kind]} for c in control if c.get(kind)]
            for kind in LOSS_KINDS}


def run_status(loss: dict) -> str:
    """``lost-control`` if a vehicle lost control, else ``lost-formation`` if an agent
    left its slot, else ``ok``."""
    return "lost-control" if loss["vehicle"] else "lost-formation" if loss["formation"] \
        else "ok"


def _warnings(sc: Scenario, trace: Trace, info: RunInfo) -> list[str]:
    """Physically meaningless configurations the run went through."""
    law, out = info.law, list[str]()
    if law is None or not law.log.sequence or len(trace.t) == 0:
        return out
    # time spent in a topology without a single edge: nobody sees anybody
    seq = law.log.sequence
    ends = [t for t, _ in seq[1:]] + [float(trace.t[-1])]
    alone = [(t0, t1) for (t0, key), t1 in zip(seq, ends, strict=True) if not key]
    if alone:
        total = sum(t1 - t0 for t0, t1 in alone)
        out.append(f"`formation.sensing_range` = {sc.formation.sensing_range!r} m "
                   f"isolates every agent for {total:.6g} s of the run (first from t = "
                   f"{alone[0][0]:.6g} s): no agent sees a neighbour, so the followers fly "
                   f"without the formation law's coupling.")
    return out
