/* The controller blocks' per-step arithmetic, for all instances in one call: the
 * compiled twins of components.control.kernels.MPCKernel and TubeKernel and of
 * LinearMPC._active_set (their numpy paths stay the reference and the fallback;
 * tests/test_kernels.py checks that both agree). Each entry point reads the fields of
 * its struct (control_args.h, generated from components/control/compiled.py). Arrays
 * are C-contiguous, row i holding instance i. No function allocates or keeps state:
 * the twins own every buffer. */
#include <math.h>
#include <stdint.h>
#include <string.h>

#include "control_args.h"
#include "kernel_math.h"

#define TINY 1e-150 /* components.control.tube.TINY */

/* The instances a controller serves this step: those with mode[i] == code, or all
 * when mode is NULL (a switching controller passes its modes, a lone block NULL). */
#define SERVES(i) (!arg->mode || arg->mode[i] == arg->code)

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
int k_mpc_select(const struct k_mpc_select_args *arg) {
    const int nz = arg->n + arg->m + arg->ne;
    int refused = 0;
    double z[256], v[512];
    if (nz > 256 || arg->nv > 512) return -1;
    for (int i = 0; i < arg->N; i++) {
        if (!SERVES(i)) continue;
        memcpy(z, arg->X + i * arg->n, arg->n * sizeof(double));
        memcpy(z + arg->n, arg->Up + i * arg->m, arg->m * sizeof(double));
        if (arg->ne) memcpy(z + arg->n + arg->m, arg->Ex + i * arg->ne, arg->ne * sizeof(double));
        affine(nz, arg->nv, z, arg->WT, v);
        int ok = 1;
        for (int j = 0; j < arg->nv && ok; j++) ok = fabs(v[j] - arg->centre[j]) <= arg->half[j];
        if (!ok) {
            memcpy(arg->Zout + i * nz, z, nz * sizeof(double));
            arg->rej[refused++] = i;
            continue;
        }
        memcpy(arg->plans + i * arg->nd, v, arg->nd * sizeof(double));
        for (int j = 0; j < arg->m; j++) arg->U[i * arg->m + j] = z[arg->n + j] + v[j];
        arg->counts[3 * i]++;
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
 * plans[i] = dU, status[i] = 1 and info[i] = (iterations, active bounds), and when
 * lamy is given lamy[i] = the largest |multiplier| of an active state or output bound
 * (v[2 nd:], the exact penalty's test of a soft design); otherwise (an empty box, NaN,
 * infeasible, too many steps) status[i] = 2 and nothing else is written: the caller
 * solves that row another way. Returns the number of failures. */
int k_mpc_qp(const struct k_mpc_qp_args *arg) {
    double v0[512], v[512], dv[512], bl[512], bh[512], lam[QP_MAXA], r[QP_MAXA];
    double y[QP_MAXA], l[QP_MAXA], L[QP_MAXA * QP_MAXA];
    int W[QP_MAXA], sg[QP_MAXA];
    int8_t in[512];
    int failed = 0;
    if (arg->nz > 256 || arg->nv > 512 || arg->nv < 0) return -1;
    for (int row = 0; row < arg->k; row++) {
        const int64_t i = arg->rows[row];
        affine(arg->nz, arg->nv, arg->Z + i * arg->nz, arg->WT, v0);
        memcpy(bl, arg->lo, arg->nv * sizeof(double));
        memcpy(bh, arg->hi, arg->nv * sizeof(double));
        int ok = 1, done = 0, a = 0, it = 0;
        if (arg->lo0)
            for (int c = 0; c < arg->m; c++) {
                bl[c] = arg->lo0[i * arg->m + c];
                bh[c] = arg->hi0[i * arg->m + c];
            }
        for (int c = 0; c < arg->m; c++) if (!(bl[c] <= bh[c])) ok = 0;  /* empty (or NaN) */
        for (int j = 0; j < arg->nv; j++) if (v0[j] != v0[j]) ok = 0;
        if (ok && arg->act) {  /* the warm start, if dual feasible */
            for (int j = 0; j < arg->nv && a < QP_MAXA; j++)
                if (arg->act[i * arg->nv + j]) { W[a] = j; sg[a++] = arg->act[i * arg->nv + j]; }
            if (a && chol_factor(a, W, arg->nv, arg->M, L)) {
                multipliers(a, W, sg, L, v0, bl, bh, y, lam);
                for (int p = 0; p < a; p++) if (sg[p] * lam[p] < 0.0) a = 0;
            } else {
                a = 0;
            }
        }
        memset(in, 0, (size_t)arg->nv);
        for (int p = 0; p < a; p++) in[W[p]] = 1;
        for (int j = 0; j < arg->nv; j++) {
            double s = v0[j];
            for (int p = 0; p < a; p++) s -= arg->M[j * arg->nv + W[p]] * lam[p];
            v[j] = s;
        }
        while (ok && it < arg->maxit) {
            int add = -1, asg = 0;
            double worst = 1e-9;
            for (int j = 0; j < arg->nv; j++) {
                if (in[j]) continue;
                if (v[j] - bh[j] > worst) { worst = v[j] - bh[j]; add = j; asg = 1; }
                if (bl[j] - v[j] > worst) { worst = bl[j] - v[j]; add = j; asg = -1; }
            }
            if (add < 0) { done = 1; break; }
            double mu = 0.0;
            for (;;) {  /* raise the new multiplier, dropping bounds whose multiplier hits 0 */
                it++;
                /* l = L^-1 M[W, add], r = -asg M[W, W]^-1 M[W, add], schur the pivot */
                double schur = arg->M[add * arg->nv + add];
                if (a) {
                    for (int p = 0; p < a; p++) y[p] = arg->M[W[p] * arg->nv + add];
                    chol_fwd(a, L, y, l);
                    chol_bwd(a, L, l, r);
                    for (int p = 0; p < a; p++) r[p] = -asg * r[p];
                    for (int p = 0; p < a; p++) schur -= l[p] * l[p];
                }
                const double viol = asg * (v[add] - (asg > 0 ? bh[add] : bl[add]));
                const int full = schur > 1e-12 * arg->M[add * arg->nv + add];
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
                for (int j = 0; j < arg->nv; j++) {
                    double s = arg->M[j * arg->nv + add] * asg;
                    for (int p = 0; p < a; p++) s += arg->M[j * arg->nv + W[p]] * r[p];
                    dv[j] = s;
                }
                for (int j = 0; j < arg->nv; j++) v[j] -= dv[j] * t;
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
                if (a && !chol_factor(a, W, arg->nv, arg->M, L)) { ok = 0; break; }
                if (it >= arg->maxit) { ok = 0; break; }
            }
        }
        if (ok && done) {  /* the multipliers and v afresh from the final active set */
            if (a) {
                if (chol_factor(a, W, arg->nv, arg->M, L)) multipliers(a, W, sg, L, v0, bl, bh, y, lam);
                else ok = 0;
            }
            for (int j = 0; ok && j < arg->nv; j++) {
                double s = v0[j];
                for (int p = 0; p < a; p++) s -= arg->M[j * arg->nv + W[p]] * lam[p];
                v[j] = s;
                if (v[j] - bh[j] > 1e-7 || bl[j] - v[j] > 1e-7) ok = 0;
            }
        }
        if (ok && done) {
            memcpy(arg->plans + i * arg->nd, v, arg->nd * sizeof(double));
            arg->status[i] = 1;
            arg->info[2 * i] = it;
            arg->info[2 * i + 1] = a;
            if (arg->lamy) {
                double big = 0.0;
                for (int p = 0; p < a; p++)
                    if (W[p] >= 2 * arg->nd) big = nmax(big, fabs(lam[p]));
                arg->lamy[i] = big;
            }
            if (arg->act) {
                memset(arg->act + i * arg->nv, 0, arg->nv);
                for (int p = 0; p < a; p++) arg->act[i * arg->nv + W[p]] = (int8_t)sg[p];
            }
        } else {
            arg->status[i] = 2;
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
int k_tube_select(const struct k_tube_select_args *arg) {
    const int nz = arg->n + arg->m + arg->ndist, nv = 2 * arg->nd;
    int refused = 0;
    double z[256], v[512], ke[64], ulo[64], uhi[64], zn[64];
    if (nz > 256 || nv > 512 || arg->m > 64 || arg->n > 64) return -1;
    for (int i = 0; i < arg->N; i++) {
        if (!SERVES(i)) continue;
        const double *x = arg->X + i * arg->n, *up = arg->Up + i * arg->m;
        double *zi = arg->Zs + i * arg->n, *vi = arg->Vs + i * arg->m;
        for (int j = 0; j < arg->m; j++) ke[j] = 0.0;
        for (int q = 0; q < arg->n; q++) {
            const double e = x[q] - zi[q];
            for (int j = 0; j < arg->m; j++) ke[j] += e * arg->KT[q * arg->m + j];
        }
        memcpy(z, zi, arg->n * sizeof(double));
        memcpy(z + arg->n, vi, arg->m * sizeof(double));
        if (arg->ndist) memcpy(z + arg->n + arg->m, arg->D + i * arg->ndist, arg->ndist * sizeof(double));
        affine(nz, nv, z, arg->WT, v);
        int ok = 1;
        for (int j = arg->m; j < nv && ok; j++) ok = fabs(v[j] - arg->centre[j]) <= arg->half[j];
        /* the first increment against the exact bounds of u_k = v_k + K e_k */
        for (int j = 0; j < arg->m; j++) {
            ulo[j] = nmax(arg->u_min[j], up[j] + arg->du_min[j]);
            uhi[j] = nmin(arg->u_max[j], up[j] + arg->du_max[j]);
            const double hi = uhi[j] - ke[j] - vi[j];
            const double lo = nmin(ulo[j] - ke[j] - vi[j], hi);
            if (ok) ok = fabs(v[j] - 0.5 * (lo + hi)) <= 0.5 * (hi - lo) + 1e-9;
        }
        if (!ok) {
            arg->rej[refused++] = i;
            continue;
        }
        memcpy(arg->plans + i * arg->nd, v, arg->nd * sizeof(double));
        int o = 0;
        for (int j = 0; j < arg->m; j++) {
            vi[j] = z[arg->n + j] + v[j];  /* the nominal input V */
            const double u = vi[j] + ke[j];
            o |= (u < ulo[j] - 1e-12) || (u > uhi[j] + 1e-12);
            arg->U[i * arg->m + j] = u;
        }
        if (o)
            for (int j = 0; j < arg->m; j++) arg->U[i * arg->m + j] = nmin(nmax(arg->U[i * arg->m + j], ulo[j]), uhi[j]);
        arg->projected[i] += o;
        arg->counts[3 * i]++;
        /* z+ = A z + B V (+ E d) */
        for (int c = 0; c < arg->n; c++) zn[c] = 0.0;
        for (int q = 0; q < arg->n; q++)
            for (int c = 0; c < arg->n; c++) zn[c] += z[q] * arg->AT[q * arg->n + c];
        for (int q = 0; q < arg->m; q++)
            for (int c = 0; c < arg->n; c++) zn[c] += vi[q] * arg->BT[q * arg->n + c];
        for (int q = 0; q < arg->ndist; q++)
            for (int c = 0; c < arg->n; c++) zn[c] += z[arg->n + arg->m + q] * arg->ET[q * arg->n + c];
        /* flushed to 0 below TINY, as components.control.tube does (subnormals are slow) */
        for (int c = 0; c < arg->n; c++) zi[c] = fabs(zn[c]) < TINY ? 0.0 : zn[c];
        for (int j = 0; j < arg->m; j++)
            if (fabs(vi[j]) < TINY) vi[j] = 0.0;
    }
    return refused;
}

