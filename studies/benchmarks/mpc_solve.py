"""Cost of one attitude-MPC solve at the paper's size (6 states, 3 inputs,
Ts = 0.01 s, Np = 20, Nc = 15): median and p90 microseconds per ``solve`` for
each QP backend, with bounds inactive (small errors: the unconstrained fast
path) and active (large errors), and the same problem (with Nc = Np, which
python-control needs) solved by python-control's ``create_mpc_iosystem``, as
a ratio measured in the same process. Also checks that both give the same
input. And the public single call against a 6 x 6 ``np.dot`` in the same
process (``solve_over_dot``: medians of interleaved rounds of 20 000 calls
each, an unconstrained solve; aim at most 5), and ``TubeMPC.solve`` the same way
(``tube_ratio_median``).

    python studies/benchmarks/mpc_solve.py [--solves 2000] [--control-solves 5]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from hycosim.components.control.mpc import QP_BACKENDS, LinearMPC
from hycosim.components.control.tube import TubeMPC
from hycosim.components.quadrotor.attitude import attitude_error_model
from hycosim.components.quadrotor.plant import QuadrotorParams, torque_bounds

P = QuadrotorParams()
A, B = attitude_error_model(P.inertia, 0.01)
TAU = torque_bounds(P)
DU = np.array([0.3, 0.3, 0.03])
Q = np.diag([1000.0] * 3 + [10.0] * 3)
R = np.eye(3)


def _states(active: bool, k: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    scale = np.array([0.5] * 3 + [2.0] * 3) if active else np.array([1e-3] * 3 + [1e-2] * 3)
    return rng.uniform(-1, 1, (k, 6)) * scale


def time_ours(solver: str, active: bool, k: int, Nc: int = 15) -> tuple[dict, LinearMPC]:
    """Closed loops of 50 steps from random starts (as the controller runs: warm
    starts apply); 'active' starts far enough that bounds bind in most solves."""
    mpc = LinearMPC(A, B, Np=20, Nc=Nc, Q=Q, R=R, u_min=-TAU, u_max=TAU, du_min=-DU,
                    du_max=DU, solver=solver)
    us, n_qp = [], 0
    starts = _states(active, max(1, k // 50))
    for x0 in starts:
        x, u = x0.copy(), np.zeros(3)
        for _ in range(50):
            t0 = time.perf_counter()
            u = mpc.solve(x, u)
            us.append(1e6 * (time.perf_counter() - t0))
            n_qp += mpc.stats.status == "optimal"
            x = A @ x + B @ u
    us = np.array(us)
    return {"median_us": round(float(np.median(us)), 2), "p90_us": round(float(np.percentile(us,
            90)), 2), "qp_solves": n_qp, "solves": len(us)}, mpc


def time_python_control(k: int) -> tuple[float, list[tuple[np.ndarray, np.ndarray]]]:
    import control
    import control.optimal as opt

    # Augmented state [xi, u_prev], input du: cost on du is an input cost, u bounds are
    # state bounds; with the x_N terminal cost the sum matches ours up to the constant x_0 term.
    Aa = np.block([[A, B], [np.zeros((3, 6)), np.eye(3)]])
    Ba = np.vstack([B, np.eye(3)])
    sys = control.ss(Aa, Ba, np.eye(9), 0, 0.01)
    Qa = np.zeros((9, 9))
    Qa[:6, :6] = Q
    cost = opt.quadratic_cost(sys, Qa, R)
    term = opt.quadratic_cost(sys, Qa, None)
    cons = [opt.input_range_constraint(sys, -DU, DU),
            opt.state_range_constraint(sys, np.r_[np.full(6, -np.inf), -TAU],
                                       np.r_[np.full(6, np.inf), TAU])]
    ctrl = opt.create_mpc_iosystem(sys, np.arange(20) * 0.01, cost, cons, terminal_cost=term)
    X = _states(True, k, seed=1)
    times, pairs = [], []
    for x in X:
        xa = np.r_[x, np.zeros(3)]
        t0 = time.perf_counter()
        du = ctrl.output(0.0, np.zeros(ctrl.nstates), xa)
        times.append(1e6 * (time.perf_counter() - t0))
        pairs.append((x, np.asarray(du).ravel()[:3]))
    return float(np.median(times)), pairs


def solve_over_dot(rounds: int = 7, calls: int = 20000) -> dict:
    """Unconstrained ``LinearMPC.solve`` on the paper's attitude design against a 6 x 6
    ``np.dot``, interleaved rounds in this process: median microseconds and their ratio."""
    mpc = LinearMPC(A, B, Np=20, Nc=15, Q=Q, R=R, u_min=-TAU, u_max=TAU, du_min=-DU,
                    du_max=DU, dt=0.01)
    x, u = _states(False, 1)[0], np.zeros(3)
    M1, M2 = np.random.default_rng(0).random((2, 6, 6))

    def per_call(f) -> float:
        t0 = time.perf_counter()
        for _ in range(calls):
            f()
        return 1e6 * (time.perf_counter() - t0) / calls

    tube = TubeMPC(A, B, Np=20, Nc=15, Q=Q, R=R, u_min=-TAU, u_max=TAU, du_min=-DU,
                   du_max=DU, dt=0.01, w_bar=np.full(6, 1e-5))
    xt = np.full(6, 1e-6)  # an error whose nominal move is unconstrained
    mpc.solve(x, u)
    assert mpc.stats.status == "unconstrained"
    tube.start(xt, u)
    tube.solve(xt, u)
    assert tube.nominal.fallbacks == 0 and tube.clipped == 0
    s, t, d = [], [], []
    for _ in range(rounds):
        s.append(per_call(lambda: mpc.solve(x, u)))
        t.append(per_call(lambda: tube.solve(xt, u)))
        d.append(per_call(lambda: np.dot(M1, M2)))
    ratios = [a / b for a, b in zip(s, d, strict=True)]
    tratios = [a / b for a, b in zip(t, d, strict=True)]
    return {"solve_us": round(float(np.median(s)), 3), "dot6x6_us": round(float(np.median(d)), 3),
            "ratio_median": round(float(np.median(ratios)), 2),
            "ratio_all": [round(r, 2) for r in ratios],
            "tube_solve_us": round(float(np.median(t)), 3),
            "tube_ratio_median": round(float(np.median(tratios)), 2),
            "tube_ratio_all": [round(r, 2) for r in tratios], "aim": 5.0}


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description="MPC solve cost")
    ap.add_argument("--solves", type=int, default=2000)
    ap.add_argument("--control-solves", type=int, default=5)
    ap.add_argument("--single-only", action="store_true",
                    help="only the single-call solve against np.dot")
    args = ap.parse_args(argv)
    res: dict = {"problem": "6 states, 3 inputs, Ts = 0.01 s, Np = 20, Nc = 15",
                 "solve_over_dot": solve_over_dot()}
    if args.single_only:
        print(json.dumps(res, indent=1))
        return res
    for solver in QP_BACKENDS:
        for active in (False, True):
            res[f"{solver}_{'active' if active else 'inactive'}"] = time_ours(
                solver, active, args.solves)[0]
    pc_median, pairs = time_python_control(args.control_solves)
    ours_nc20, mpc20 = time_ours("daqp", True, args.solves, Nc=20)
    diffs = [float(np.max(np.abs(mpc20.solve(x, np.zeros(3)) - du))) for x, du in pairs]
    res["python_control_nc20_active"] = {"median_us": round(pc_median, 1),
                                         "solves": args.control_solves}
    res["daqp_nc20_active"] = ours_nc20
    res["ratio_python_control_to_ours"] = round(pc_median / ours_nc20["median_us"], 1)
    res["max_input_difference_Nm"] = max(diffs)
    res["aim_median_us"] = 25.0
    print(json.dumps(res, indent=1))
    return res


if __name__ == "__main__":
    main()
