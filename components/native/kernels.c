/* Per-step arithmetic of the fleet blocks, for all instances in one call.
 *
 * Each function is the compiled twin of a numpy path in the block that calls it
 * (named above each function); the numpy path stays the reference and the
 * fallback, and tests/test_kernels.py checks that both agree. Arrays are C-contiguous
 * float64, row i holding instance i. No function allocates or keeps state: the
 * kernel objects of components/native own every buffer.
 */
#include <math.h>
#include <stdint.h>
#include <string.h>

#include "kernel_args.h"

#define PI 3.141592653589793238462643383279502884
#define TINY 1e-150 /* components.control.tube.TINY */

/* numpy's maximum and minimum: a NaN in either argument gives NaN (C's fmax/fmin
 * would drop it and turn a NaN input into a finite output). */
static double nmax(double a, double b) { return (a != a || a > b) ? a : b; }
static double nmin(double a, double b) { return (a != a || a < b) ? a : b; }

/* numpy's float remainder (the sign of the divisor, Python semantics). */
static double py_mod(double a, double b) {
    double r = fmod(a, b);
    if (r != 0.0) {
        if ((b < 0.0) != (r < 0.0)) r += b;
    } else {
        r = copysign(0.0, b);
    }
    return r;
}

/* The instances a controller serves this step: those with mode[i] == code, or all
 * when mode is NULL (a switching controller passes its modes, a lone block NULL). */
#define SERVES(i) (!mode || mode[i] == code)

/* z @ WT: v (nv) from z (nz), WT row-major nz x nv. */
static void affine(int nz, int nv, const double *z, const double *WT, double *v) {
    for (int j = 0; j < nv; j++) v[j] = 0.0;
    for (int q = 0; q < nz; q++) {
        const double zq = z[q];
        const double *w = WT + q * nv;
        for (int j = 0; j < nv; j++) v[j] += zq * w[j];
    }
}

/* components.control.mpc.LinearMPC.solve_rows, the unconstrained path, for the
 * instances served (SERVES). For instance i: z = [X[i] (n), Up[i] (m), Ex[i] (ne)],
 * v = W z (nv rows: 2 nd, and more for LinearMPC.solve, whose extra rows test u_prev),
 * accepted when |v_j - centre_j| <= half_j for all j. An
 * accepted instance gets plans[i] = v[:nd], U[i] = Up[i] + v[:m] and one more
 * unconstrained solve in counts[i, 0]; a refused one is left untouched, its z goes
 * to Zout[i] and its index to rej (the caller solves the QP). Returns how many
 * were refused (-1 if the sizes exceed the stack buffers). */
static int mpc_select(int N, const int64_t *mode, int64_t code, int n, int m, int ne, int nd,
               const double *X, const double *Up, const double *Ex, const double *WT,
               const double *centre, const double *half, double *plans, double *U,
               double *Zout, int64_t *counts, int64_t *rej, int nv) {
    const int nz = n + m + ne;
    int refused = 0;
    double z[256], v[512];
    if (nz > 256 || nv > 512) return -1;
    for (int i = 0; i < N; i++) {
        if (!SERVES(i)) continue;
        memcpy(z, X + i * n, n * sizeof(double));
        memcpy(z + n, Up + i * m, m * sizeof(double));
        if (ne) memcpy(z + n + m, Ex + i * ne, ne * sizeof(double));
        affine(nz, nv, z, WT, v);
        int ok = 1;
        for (int j = 0; j < nv && ok; j++) ok = fabs(v[j] - centre[j]) <= half[j];
        if (!ok) {
            memcpy(Zout + i * nz, z, nz * sizeof(double));
            rej[refused++] = i;
            continue;
        }
        memcpy(plans + i * nd, v, nd * sizeof(double));
        for (int j = 0; j < m; j++) U[i * m + j] = z[n + j] + v[j];
        counts[3 * i]++;
    }
    return refused;
}

#define QP_MAXA 64 /* components.control.mpc.QP_MAX_ACTIVE */

#define QL(p, q) L[(p) * QP_MAXA + (q)]

/* The Cholesky factor L (row stride QP_MAXA) of M[W, W] (M is nv x nv). Returns 0 when
 * it is not numerically positive definite (a pivot below 1e-13 of the largest diagonal
 * entry). */
static int chol_factor(int a, const int *W, int nv, const double *M, double *L) {
    double dmax = 0.0;
    for (int p = 0; p < a; p++) dmax = nmax(dmax, M[W[p] * nv + W[p]]);
    for (int p = 0; p < a; p++) {
        for (int q = 0; q <= p; q++) {
            double s = M[W[p] * nv + W[q]];
            for (int r = 0; r < q; r++) s -= QL(p, r) * QL(q, r);
            if (p == q) {
                if (!(s > 1e-13 * dmax)) return 0;
                QL(p, p) = sqrt(s);
            } else {
                QL(p, q) = s / QL(q, q);
            }
        }
    }
    return 1;
}

/* y = L^-1 b and x = L^-T y. */
static void chol_fwd(int a, const double *L, const double *b, double *y) {
    for (int p = 0; p < a; p++) {
        double s = b[p];
        for (int r = 0; r < p; r++) s -= QL(p, r) * y[r];
        y[p] = s / QL(p, p);
    }
}

static void chol_bwd(int a, const double *L, const double *y, double *x) {
    for (int p = a - 1; p >= 0; p--) {
        double s = y[p];
        for (int r = p + 1; r < a; r++) s -= QL(r, p) * x[r];
        x[p] = s / QL(p, p);
    }
}

/* lam = M[W, W]^-1 (v0[W] - b[W]) with the factor L: the multipliers of the set W. */
static void multipliers(int a, const int *W, const int *sg, const double *L, const double *v0,
                        const double *bl, const double *bh, double *y, double *lam) {
    for (int p = 0; p < a; p++) y[p] = v0[W[p]] - (sg[p] > 0 ? bh[W[p]] : bl[W[p]]);
    chol_fwd(a, L, y, y);
    chol_bwd(a, L, y, lam);
}

/* components.control.mpc.LinearMPC._active_set for the rows listed in rows[0..k): the
 * condensed QP min 1/2 dU'H dU + (F z)'dU s.t. lo <= v <= hi on v = W z - M_:A lam
 * (M = S H^-1 S', v[:nd] = dU), by Goldfarb and Idnani's dual active set: from a dual
 * feasible start (the warm set act[i] when its multipliers have the right signs, else
 * none), add the most violated bound (beyond 1e-9), stepping its multiplier up and
 * dropping an active bound whose multiplier reaches 0 on the way, until none is
 * violated. Row i: z = Z[i], bounds lo/hi with the first m replaced by lo0[i]/hi0[i]
 * when given; act[i] (+1 upper, -1 lower, 0 free) updated when given. On success
 * plans[i] = dU, status[i] = 1 and info[i] = (iterations, active bounds); otherwise
 * (an empty box, NaN, infeasible, too many steps) status[i] = 2 and nothing else is
 * written: the caller solves that row another way. Returns the number of failures. */
static int mpc_qp(int k, const int64_t *rows, int nz, int nv, int nd, int m, const double *Z,
                  const double *WT, const double *M, const double *lo, const double *hi,
                  const double *lo0, const double *hi0, int8_t *act, double *plans,
                  int8_t *status, int64_t *info, int maxit) {
    double v0[512], v[512], dv[512], bl[512], bh[512], lam[QP_MAXA], r[QP_MAXA];
    double y[QP_MAXA], l[QP_MAXA], L[QP_MAXA * QP_MAXA];
    int W[QP_MAXA], sg[QP_MAXA];
    int8_t in[512];
    int failed = 0;
    if (nz > 256 || nv > 512 || nv < 0) return -1;
    for (int row = 0; row < k; row++) {
        const int64_t i = rows[row];
        affine(nz, nv, Z + i * nz, WT, v0);
        memcpy(bl, lo, nv * sizeof(double));
        memcpy(bh, hi, nv * sizeof(double));
        int ok = 1, done = 0, a = 0, it = 0;
        if (lo0)
            for (int c = 0; c < m; c++) {
                bl[c] = lo0[i * m + c];
                bh[c] = hi0[i * m + c];
            }
        for (int c = 0; c < m; c++) if (!(bl[c] <= bh[c])) ok = 0;  /* empty (or NaN) */
        for (int j = 0; j < nv; j++) if (v0[j] != v0[j]) ok = 0;
        if (ok && act) {  /* the warm start, if dual feasible */
            for (int j = 0; j < nv && a < QP_MAXA; j++)
                if (act[i * nv + j]) { W[a] = j; sg[a++] = act[i * nv + j]; }
            if (a && chol_factor(a, W, nv, M, L)) {
                multipliers(a, W, sg, L, v0, bl, bh, y, lam);
                for (int p = 0; p < a; p++) if (sg[p] * lam[p] < 0.0) a = 0;
            } else {
                a = 0;
            }
        }
        memset(in, 0, (size_t)nv);
        for (int p = 0; p < a; p++) in[W[p]] = 1;
        for (int j = 0; j < nv; j++) {
            double s = v0[j];
            for (int p = 0; p < a; p++) s -= M[j * nv + W[p]] * lam[p];
            v[j] = s;
        }
        while (ok && it < maxit) {
            int add = -1, asg = 0;
            double worst = 1e-9;
            for (int j = 0; j < nv; j++) {
                if (in[j]) continue;
                if (v[j] - bh[j] > worst) { worst = v[j] - bh[j]; add = j; asg = 1; }
                if (bl[j] - v[j] > worst) { worst = bl[j] - v[j]; add = j; asg = -1; }
            }
            if (add < 0) { done = 1; break; }
            double mu = 0.0;
            for (;;) {  /* raise the new multiplier, dropping bounds whose multiplier hits 0 */
                it++;
                /* l = L^-1 M[W, add], r = -asg M[W, W]^-1 M[W, add], schur the pivot */
                double schur = M[add * nv + add];
                if (a) {
                    for (int p = 0; p < a; p++) y[p] = M[W[p] * nv + add];
                    chol_fwd(a, L, y, l);
                    chol_bwd(a, L, l, r);
                    for (int p = 0; p < a; p++) r[p] = -asg * r[p];
                    for (int p = 0; p < a; p++) schur -= l[p] * l[p];
                }
                const double viol = asg * (v[add] - (asg > 0 ? bh[add] : bl[add]));
                const int full = schur > 1e-12 * M[add * nv + add];
                const double t_full = full ? viol / schur : 0.0;
                int drop = -1;
                double t_part = 0.0;
                for (int p = 0; p < a; p++) {
                    const double dmu = sg[p] * r[p];
                    if (dmu < 0.0) {
                        const double tp = (sg[p] * lam[p]) / -dmu;
                        if (drop < 0 || tp < t_part) { t_part = tp; drop = p; }
                    }
                }
                if (!full && drop < 0) { ok = 0; break; }  /* infeasible */
                const int partial = drop >= 0 && (!full || t_part < t_full);
                const double t = partial ? t_part : t_full;
                for (int j = 0; j < nv; j++) {
                    double s = M[j * nv + add] * asg;
                    for (int p = 0; p < a; p++) s += M[j * nv + W[p]] * r[p];
                    dv[j] = s;
                }
                for (int j = 0; j < nv; j++) v[j] -= dv[j] * t;
                for (int p = 0; p < a; p++) lam[p] += r[p] * t;
                mu += t;
                if (!partial) {  /* the bound joins: one more row of L */
                    if (a == QP_MAXA) { ok = 0; break; }
                    for (int p = 0; p < a; p++) QL(a, p) = l[p];
                    QL(a, a) = sqrt(schur);
                    W[a] = add;
                    sg[a] = asg;
                    in[add] = 1;
                    lam[a++] = asg * mu;
                    break;
                }
                in[W[drop]] = 0;
                for (int p = drop; p < a - 1; p++) {
                    W[p] = W[p + 1];
                    sg[p] = sg[p + 1];
                    lam[p] = lam[p + 1];
                }
                a--;
                if (a && !chol_factor(a, W, nv, M, L)) { ok = 0; break; }
                if (it >= maxit) { ok = 0; break; }
            }
        }
        if (ok && done) {  /* the multipliers and v afresh from the final active set */
            if (a) {
                if (chol_factor(a, W, nv, M, L)) multipliers(a, W, sg, L, v0, bl, bh, y, lam);
                else ok = 0;
            }
            for (int j = 0; ok && j < nv; j++) {
                double s = v0[j];
                for (int p = 0; p < a; p++) s -= M[j * nv + W[p]] * lam[p];
                v[j] = s;
                if (v[j] - bh[j] > 1e-7 || bl[j] - v[j] > 1e-7) ok = 0;
            }
        }
        if (ok && done) {
            memcpy(plans + i * nd, v, nd * sizeof(double));
            status[i] = 1;
            info[2 * i] = it;
            info[2 * i + 1] = a;
            if (act) {
                memset(act + i * nv, 0, nv);
                for (int p = 0; p < a; p++) act[i * nv + W[p]] = (int8_t)sg[p];
            }
        } else {
            status[i] = 2;
            failed++;
        }
    }
    return failed;
}

/* components.control.tube.TubeMPC.solve_rows where the nominal MPC takes its
 * unconstrained path, for the instances served. Zs (N x n), Vs (N x m) and plans
 * (N x nd) are the per-instance nominal state, input and plan, D (N x ndist) the
 * disturbance estimate or NULL. KT (n x m), AT (n x n), BT (m x n), ET (ndist x n)
 * are the transposed gain and model matrices; WT, centre, half the nominal MPC's
 * fast-path data (nz = n + m + ndist). An instance whose nominal move fails the box
 * test is left untouched and listed in rej (the caller redoes it with the QP).
 * Otherwise U[i] is written, its Zs, Vs, plans advanced, counts[i, 0] and, when u
 * had to be projected onto the hard bounds, projected[i] incremented. Returns how
 * many were refused (-1 if the sizes exceed the stack buffers). */
static int tube_select(int N, const int64_t *mode, int64_t code, int n, int m, int ndist, int nd,
                const double *X, const double *Up, const double *D, double *Zs, double *Vs,
                double *plans, const double *KT, const double *AT, const double *BT,
                const double *ET, const double *u_min, const double *u_max,
                const double *du_min, const double *du_max, const double *WT,
                const double *centre, const double *half, double *U, int64_t *projected,
                int64_t *counts, int64_t *rej) {
    const int nz = n + m + ndist, nv = 2 * nd;
    int refused = 0;
    double z[256], v[512], ke[64], ulo[64], uhi[64], zn[64];
    if (nz > 256 || nv > 512 || m > 64 || n > 64) return -1;
    for (int i = 0; i < N; i++) {
        if (!SERVES(i)) continue;
        const double *x = X + i * n, *up = Up + i * m;
        double *zi = Zs + i * n, *vi = Vs + i * m;
        for (int j = 0; j < m; j++) ke[j] = 0.0;
        for (int q = 0; q < n; q++) {
            const double e = x[q] - zi[q];
            for (int j = 0; j < m; j++) ke[j] += e * KT[q * m + j];
        }
        memcpy(z, zi, n * sizeof(double));
        memcpy(z + n, vi, m * sizeof(double));
        if (ndist) memcpy(z + n + m, D + i * ndist, ndist * sizeof(double));
        affine(nz, nv, z, WT, v);
        int ok = 1;
        for (int j = m; j < nv && ok; j++) ok = fabs(v[j] - centre[j]) <= half[j];
        /* the first increment against the exact bounds of u_k = v_k + K e_k */
        for (int j = 0; j < m; j++) {
            ulo[j] = nmax(u_min[j], up[j] + du_min[j]);
            uhi[j] = nmin(u_max[j], up[j] + du_max[j]);
            const double hi = uhi[j] - ke[j] - vi[j];
            const double lo = nmin(ulo[j] - ke[j] - vi[j], hi);
            if (ok) ok = fabs(v[j] - 0.5 * (lo + hi)) <= 0.5 * (hi - lo) + 1e-9;
        }
        if (!ok) {
            rej[refused++] = i;
            continue;
        }
        memcpy(plans + i * nd, v, nd * sizeof(double));
        int o = 0;
        for (int j = 0; j < m; j++) {
            vi[j] = z[n + j] + v[j];  /* the nominal input V */
            const double u = vi[j] + ke[j];
            o |= (u < ulo[j] - 1e-12) || (u > uhi[j] + 1e-12);
            U[i * m + j] = u;
        }
        if (o)
            for (int j = 0; j < m; j++) U[i * m + j] = nmin(nmax(U[i * m + j], ulo[j]), uhi[j]);
        projected[i] += o;
        counts[3 * i]++;
        /* z+ = A z + B V (+ E d) */
        for (int c = 0; c < n; c++) zn[c] = 0.0;
        for (int q = 0; q < n; q++)
            for (int c = 0; c < n; c++) zn[c] += z[q] * AT[q * n + c];
        for (int q = 0; q < m; q++)
            for (int c = 0; c < n; c++) zn[c] += vi[q] * BT[q * n + c];
        for (int q = 0; q < ndist; q++)
            for (int c = 0; c < n; c++) zn[c] += z[n + m + q] * ET[q * n + c];
        /* flushed to 0 below TINY, as components.control.tube does (subnormals are slow) */
        for (int c = 0; c < n; c++) zi[c] = fabs(zn[c]) < TINY ? 0.0 : zn[c];
        for (int j = 0; j < m; j++)
            if (fabs(vi[j]) < TINY) vi[j] = 0.0;
    }
    return refused;
}

/* components.quadrotor.position.PositionLayer.output: desired acceleration ->
 * thrust and desired attitude (limits, then the exact inversion).
 * p = [m, g, f_lo, f_hi, tan(max_tilt), psi_ref]. */
static void position_output(int N, const double *accel, const double *state, const double *d_hat,
                     const double *p, double *f_t, double *att, double *cmd) {
    const double mass = p[0], g = p[1], f_lo = p[2], f_hi = p[3], tan_tilt = p[4];
    for (int i = 0; i < N; i++) {
        const double a0 = accel[3 * i] - d_hat[3 * i], a1i = accel[3 * i + 1] - d_hat[3 * i + 1];
        const double a2i = accel[3 * i + 2] - d_hat[3 * i + 2];
        double a3 = nmax(a2i + g, f_lo / mass);
        const double horiz = hypot(a0, a1i), hmax = a3 * tan_tilt;
        const double scale = horiz > hmax ? hmax / (horiz > 0 ? horiz : 1.0) : 1.0;
        const double ax = a0 * scale, ay = a1i * scale, az = a3 - g;
        a3 = az + g;
        const double psi = state[12 * i + 8], c = cos(psi), s = sin(psi);
        const double b1 = ax * c + ay * s, b2 = ax * s - ay * c;
        const double theta = atan2(b1, a3), phi = atan2(b2, hypot(b1, a3));
        const double f = mass * a3 / (cos(phi) * cos(theta));
        f_t[i] = nmin(nmax(f, f_lo), f_hi);
        att[3 * i] = phi;
        att[3 * i + 1] = theta;
        att[3 * i + 2] = p[5];
        cmd[3 * i] = ax;
        cmd[3 * i + 1] = ay;
        cmd[3 * i + 2] = az;
    }
}

/* components.quadrotor.position.PositionLayer.do_step: the disturbance observer.
 * With has_prev, d_out = d_hat + alpha ((v - v_prev)/h - a_pred - d_hat), else
 * d_out = d_hat; always v_out = v and a_out = the acceleration the thrust f_t and
 * the attitude of ``state`` give. p = [m, g, alpha, h]. */
static void position_observer(int N, int has_prev, const double *state, const double *f_t,
                       const double *v_prev, const double *a_pred, const double *d_hat,
                       const double *p, double *v_out, double *a_out, double *d_out) {
    const double mass = p[0], g = p[1], alpha = p[2], h = p[3];
    for (int i = 0; i < N; i++) {
        const double *x = state + 12 * i;
        for (int j = 0; j < 3; j++) {
            const double v = x[3 + j];
            d_out[3 * i + j] = has_prev ? d_hat[3 * i + j] +
                alpha * ((v - v_prev[3 * i + j]) / h - a_pred[3 * i + j] - d_hat[3 * i + j])
                : d_hat[3 * i + j];
            v_out[3 * i + j] = v;
        }
        const double cph = cos(x[6]), cth = cos(x[7]), cps = cos(x[8]);
        const double sph = sin(x[6]), sth = sin(x[7]), sps = sin(x[8]);
        const double a = f_t[i] / mass, sth_cph = sth * cph;
        a_out[3 * i] = (cps * sth_cph + sps * sph) * a;
        a_out[3 * i + 1] = (sps * sth_cph - cps * sph) * a;
        a_out[3 * i + 2] = cth * cph * a - g;
    }
}

/* components.quadrotor.attitude.AttitudeError.output: xi = [e, e'], the yaw error
 * wrapped to [-pi, pi), e' by a backward difference of the reference; prev_ref then
 * holds this reference. */
static void attitude_error(int N, int started, double dt, const double *state, const double *ref,
                           double *prev_ref, double *xi) {
    for (int i = 0; i < N; i++) {
        const double *x = state + 12 * i, *r = ref + 3 * i;
        double *pr = prev_ref + 3 * i, *o = xi + 6 * i;
        for (int j = 0; j < 3; j++) o[j] = x[6 + j] - r[j];
        o[2] = py_mod(o[2] + PI, 2 * PI) - PI;
        for (int j = 0; j < 3; j++) {
            o[3 + j] = started ? x[9 + j] - (r[j] - pr[j]) / dt : x[9 + j];
            pr[j] = r[j];  /* the reference of this sample, for the next difference */
        }
    }
}

/* components.formation.consensus.ConsensusLaw.output: the formation law through
 * padded neighbour lists (row i: neighbours nbr[i, :dmax], weights w, padding
 * with weight 0). With e = p - offset - r_p and de = v - r_v:
 * Ge = gdiag e - A e, Gde likewise; acc = -k1 Ge - k2 Gde + ff, ff = a_hat for
 * followers and the reference acceleration for leaders.
 * p = [k1, k2]; out: acc (N x 3), Z = [Ge, Gde] (N x 6), ff (N x 3). */
static void consensus_output(int N, int dmax, const double *state, const double *ref,
                      const double *offsets, const int64_t *nbr, const double *w,
                      const double *gdiag, const int8_t *leader, const double *a_hat,
                      const double *p, double *acc, double *Z, double *ff) {
    const double k1 = p[0], k2 = p[1];
    for (int i = 0; i < N; i++) {
        double ae[3] = {0, 0, 0}, ade[3] = {0, 0, 0};
        for (int q = 0; q < dmax; q++) {
            const int64_t j = nbr[i * dmax + q];
            const double wq = w[i * dmax + q];
            const double *xj = state + 12 * j;
            for (int c = 0; c < 3; c++) {
                ae[c] += wq * (xj[c] - offsets[3 * j + c] - ref[c]);
                ade[c] += wq * (xj[3 + c] - ref[3 + c]);
            }
        }
        const double *xi = state + 12 * i;
        for (int c = 0; c < 3; c++) {
            const double e = xi[c] - offsets[3 * i + c] - ref[c], de = xi[3 + c] - ref[3 + c];
            const double ge = gdiag[i] * e - ae[c], gde = gdiag[i] * de - ade[c];
            const double f = leader[i] ? ref[6 + c] : a_hat[3 * i + c];
            Z[6 * i + c] = ge;
            Z[6 * i + 3 + c] = gde;
            ff[3 * i + c] = f;
            acc[3 * i + c] = -k1 * ge - k2 * gde + f;
        }
    }
}

/* components.formation.consensus.ConsensusLaw.do_step: the distributed estimate
 * of the leader's acceleration, a_hat += gamma h (A a_hat - deg a_hat + b (r_a - a_hat)).
 * p = [gamma * h]; ref_acc (3,); deg and b (N,). Writes a_out. */
static void consensus_estimator(int N, int dmax, const int64_t *nbr, const double *w,
                         const double *deg, const double *b, const double *ref_acc,
                         const double *a_hat, const double *p, double *a_out) {
    for (int i = 0; i < N; i++) {
        double s[3] = {0, 0, 0};
        for (int q = 0; q < dmax; q++) {
            const int64_t j = nbr[i * dmax + q];
            for (int c = 0; c < 3; c++) s[c] += w[i * dmax + q] * a_hat[3 * j + c];
        }
        for (int c = 0; c < 3; c++) {
            const double a = a_hat[3 * i + c];
            a_out[3 * i + c] = a + p[0] * (s[c] - deg[i] * a + b[i] * (ref_acc[c] - a));
        }
    }
}

/* components.quadrotor.mixer.Mixer.output: commanded [f_t, tau] -> rotor thrusts
 * (unmixed by UT, 4 x 4 row-major, saturated to [0, t_max]; or the lagged thrusts
 * ``lag`` when not NULL), times the efficiencies ``eta`` (N x 4, or NULL), re-mixed
 * by MT into w = [f_t, tau]. sat[i] counts the rotors that hit a limit. */
static void mixer_output(int N, const double *f_t, const double *tau, const double *UT,
                  const double *MT, double t_max, const double *eta, const double *lag,
                  double *T, double *w, double *sat) {
    for (int i = 0; i < N; i++) {
        const double c[4] = {f_t[i], tau[3 * i], tau[3 * i + 1], tau[3 * i + 2]};
        double *Ti = T + 4 * i;
        int n = 0;
        for (int j = 0; j < 4; j++) {
            double v;
            if (lag) {
                v = lag[4 * i + j];
            } else {
                double raw = 0.0;
                for (int q = 0; q < 4; q++) raw += c[q] * UT[4 * q + j];
                v = nmin(nmax(raw, 0.0), t_max);
                n += v != raw;
            }
            Ti[j] = eta ? v * eta[4 * i + j] : v;
        }
        for (int j = 0; j < 4; j++) {
            double s = 0.0;
            for (int q = 0; q < 4; q++) s += Ti[q] * MT[4 * q + j];
            w[4 * i + j] = s;
        }
        sat[i] = (double)n;
    }
}

/* The entry points the blocks call: one argument, a pointer to the kernel's struct of
 * named fields (kernel_args.h, generated from the declarations in
 * components/native/__init__.py, which ctypes uses too). */

int k_mpc_select(const struct k_mpc_select_args *a) {
    return mpc_select(a->N, a->mode, a->code, a->n, a->m, a->ne, a->nd, a->X, a->Up, a->Ex,
                      a->WT, a->centre, a->half, a->plans, a->U, a->Zout, a->counts, a->rej,
                      a->nv);
}

int k_mpc_qp(const struct k_mpc_qp_args *a) {
    return mpc_qp(a->k, a->rows, a->nz, a->nv, a->nd, a->m, a->Z, a->WT, a->M, a->lo, a->hi,
                  a->lo0, a->hi0, a->act, a->plans, a->status, a->info, a->maxit);
}

int k_tube_select(const struct k_tube_select_args *a) {
    return tube_select(a->N, a->mode, a->code, a->n, a->m, a->ndist, a->nd, a->X, a->Up, a->D,
                       a->Zs, a->Vs, a->plans, a->KT, a->AT, a->BT, a->ET, a->u_min, a->u_max,
                       a->du_min, a->du_max, a->WT, a->centre, a->half, a->U, a->projected,
                       a->counts, a->rej);
}

int k_position_output(const struct k_position_output_args *a) {
    position_output(a->N, a->accel, a->state, a->d_hat, a->p, a->f_t, a->att, a->cmd);
    return 0;
}

int k_position_observer(const struct k_position_observer_args *a) {
    position_observer(a->N, a->has_prev, a->state, a->f_t, a->v_prev, a->a_pred, a->d_hat,
                      a->p, a->v_out, a->a_out, a->d_out);
    return 0;
}

int k_attitude_error(const struct k_attitude_error_args *a) {
    attitude_error(a->N, a->started, a->dt, a->state, a->ref, a->prev_ref, a->xi);
    return 0;
}

int k_consensus_output(const struct k_consensus_output_args *a) {
    consensus_output(a->N, a->dmax, a->state, a->ref, a->offsets, a->nbr, a->w, a->gdiag,
                     a->leader, a->a_hat, a->p, a->acc, a->Z, a->ff);
    return 0;
}

int k_consensus_estimator(const struct k_consensus_estimator_args *a) {
    consensus_estimator(a->N, a->dmax, a->nbr, a->w, a->deg, a->b, a->ref_acc, a->a_hat, a->p,
                        a->a_out);
    return 0;
}

int k_mixer_output(const struct k_mixer_output_args *a) {
    mixer_output(a->N, a->f_t, a->tau, a->UT, a->MT, a->t_max, a->eta, a->lag, a->T, a->w,
                 a->sat);
    return 0;
}
