/* The controller blocks' per-step arithmetic, for all instances in one call: the
 * compiled twins of components.control.kernels.MPCKernel and TubeKernel and of
 * LinearMPC._active_set (their numpy paths stay the reference and the fallback;
 * tests/components/test_kernels.py checks that both agree). Each entry point reads the fields of
 * its struct (control_args.h, generated from components/control/compiled.py). Arrays
 * are C-contiguous, row i holding instance i. No function allocates or keeps state:
 * the twins own every buffer. */
#include <math.h>
#include <stdint.h>
#include <string.h>

#include "control_args.h"
#include "kernel_math.h"

#define TINY 1e-150 /* components.control.tube.TINY */

/* The QP data of one design as qp_row reads it (k_mpc_qp's fields, or a select kernel's
 * group's). */
struct qp_design {
    int nz, nv, nd, m, maxit, ny0;
    const double *WT, *M, *lo, *hi;
};

static int qp_row(const struct qp_design *q, const double *z, const double *lo0,
                  const double *hi0, int8_t *act, double *plan, int64_t *info, double *lamy);

/* A select kernel's QP for the rows its box test refuses (when arg->M is given): the
 * design of instance i's group (offsets moff into M, voff into qlo and qhi). */
#define QP_OF(i)                                                                       \
    const struct qp_design qd_ = {nz, nv, nd, arg->m,                                 \
        (int)(arg->group ? arg->maxitg[g_] : arg->maxit), 2 * nd, WT,                 \
        arg->M + (arg->group ? arg->moff[g_] : 0),                                    \
        arg->qlo + (arg->group ? arg->voff[g_] : 0),                                  \
        arg->qhi + (arg->group ? arg->voff[g_] : 0)}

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

/* Four doubles as one operand (GCC's and Clang's vector extension: two SSE2 operations on
 * x86-64, one AVX2 operation in the AVX2 clones below, NEON pairs on arm64, scalars
 * elsewhere); each lane rounds as the scalar operation does, so every clone gives the
 * same numbers. */
typedef double v4d __attribute__((vector_size(32)));
typedef long long v4i __attribute__((vector_size(32)));
#define LD4(p) ({ v4d r_; memcpy(&r_, (p), sizeof r_); r_; })
#define ST4(p, x) do { v4d x_ = (x); memcpy((p), &x_, sizeof x_); } while (0)

/* The entry points that run the products: also built for AVX2, chosen when the library
 * loads (GCC's function clones, on x86-64 Linux; the generic build elsewhere). No
 * -march: the build cache is shared by machines. */
#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__) && defined(__linux__)
#define CLONES __attribute__((target_clones("avx2", "default")))
#else
#define CLONES
#endif

/* Rows r0..r1 of z @ WT, each summed in the order of q as affine's: sixteen rows at a
 * time in registers (the plain loop reads and writes all of v once per entry of z). */
static inline __attribute__((always_inline)) void affine_rows(
    int nz, int nv, int r0, int r1, const double *z, const double *WT, double *v) {
    int j = r0;
    for (; j + 16 <= r1; j += 16) {  /* (the loop's own cost spread over more rows) */
        v4d a0 = {0.0, 0.0, 0.0, 0.0}, a1 = a0, a2 = a0, a3 = a0;
        const double *w = WT + j;
        for (int q = 0; q < nz; q++, w += nv) {
            const v4d zq = {z[q], z[q], z[q], z[q]};
            a0 += zq * LD4(w);
            a1 += zq * LD4(w + 4);
            a2 += zq * LD4(w + 8);
            a3 += zq * LD4(w + 12);
        }
        ST4(v + j, a0);
        ST4(v + j + 4, a1);
        ST4(v + j + 8, a2);
        ST4(v + j + 12, a3);
    }
    if (j + 8 <= r1) {
        v4d a0 = {0.0, 0.0, 0.0, 0.0}, a1 = a0;
        const double *w = WT + j;
        for (int q = 0; q < nz; q++, w += nv) {
            const v4d zq = {z[q], z[q], z[q], z[q]};
            a0 += zq * LD4(w);
            a1 += zq * LD4(w + 4);
        }
        ST4(v + j, a0);
        ST4(v + j + 4, a1);
        j += 8;
    }
    if (j + 4 <= r1) {
        v4d a0 = {0.0, 0.0, 0.0, 0.0};
        const double *w = WT + j;
        for (int q = 0; q < nz; q++, w += nv) a0 += (v4d){z[q], z[q], z[q], z[q]} * LD4(w);
        ST4(v + j, a0);
        j += 4;
    }
    for (; j < r1; j++) {
        double s = 0.0;
        for (int q = 0; q < nz; q++) s += z[q] * WT[q * nv + j];
        v[j] = s;
    }
}

/* The unconstrained plan's v = W z of a condensed design (components.control.mpc):
 * W = [K; Tc K + 1 (u_prev); rest], with Tc the increments' running sums (u_{k+i} =
 * u_prev + sum_{j <= i} du_j), so rows nd..2 nd are computed as those sums (up: u_prev,
 * m entries) instead of nz products each; they equal the product to rounding, and only
 * the box test reads them. Rows 0..nd and 2 nd..nv are z @ WT. */
static inline __attribute__((always_inline)) void plan_rows(
    int nz, int nv, int nd, int m, const double *z, const double *up, const double *WT,
    double *v) {
    affine_rows(nz, nv, 0, nd, z, WT, v);
    for (int c = 0; c < m; c++) {  /* input c's running sum, held in a register */
        double s = up[c];
        for (int k = c; k < nd; k += m) {
            s += v[k];
            v[nd + k] = s;
        }
    }
    affine_rows(nz, nv, 2 * nd, nv, z, WT, v);
}

/* Whether |v_j - centre_j| <= half_j for j in r0..r1 (NaN fails), four rows at a time
 * and without an early exit (a branch per row costs more than the rows it saves). */
static inline __attribute__((always_inline)) int in_box(
    int r0, int r1, const double *v, const double *centre, const double *half) {
    const long long mg = 0x7fffffffffffffffLL;  /* all but the sign */
    const v4i mag = {mg, mg, mg, mg};
    v4i ok = {-1, -1, -1, -1};
    int j = r0;
    for (; j + 4 <= r1; j += 4) {
        const v4d d = (v4d)((v4i)(LD4(v + j) - LD4(centre + j)) & mag);
        ok &= (v4i)(d <= LD4(half + j));
    }
    int good = ok[0] && ok[1] && ok[2] && ok[3];
    for (; j < r1; j++) good &= fabs(v[j] - centre[j]) <= half[j];
    return good;
}

/* components.control.mpc.LinearMPC.solve_rows, the unconstrained path, for the
 * instances served (SERVES). For instance i: z = [X[i] (n), Up[i] (m), Ex[i] (ne)],
 * v = W z (nv rows: 2 nd, and more for LinearMPC.solve, whose extra rows test u_prev),
 * accepted when |v_j - centre_j| <= half_j for all j. An
 * accepted instance gets plans[i] = v[:nd], U[i] = Up[i] + v[:m] and one more
 * unconstrained solve in counts[i, 0]; a refused one is left untouched, its z goes
 * to Zout[i] and its index to rej (the caller solves the QP). Returns how many
 * were refused (-1 if the sizes exceed the stack buffers).
 *
 * Tuning groups (group not NULL): instance i uses design g = group[i], whose W' starts
 * at entry woff[g] of WT, its centre and half at entry voff[g], with nvg[g] rows of v
 * and a plan of ndg[g] entries; the plans' rows are ps apart (the widest plan). Without
 * groups every instance uses WT, centre, half, nv and nd, and ps is nd. */
#define DESIGN_OF(i, NV)                                                      \
    const int64_t g_ = arg->group ? arg->group[i] : 0;                        \
    const double *WT = arg->WT + (arg->group ? arg->woff[g_] : 0);            \
    const double *centre = arg->centre + (arg->group ? arg->voff[g_] : 0);    \
    const double *half = arg->half + (arg->group ? arg->voff[g_] : 0);        \
    const int nv = arg->group ? (int)arg->nvg[g_] : (NV);                     \
    const int nd = arg->group ? (int)arg->ndg[g_] : arg->nd

CLONES int k_mpc_select(const struct k_mpc_select_args *arg) {
    const int nz = arg->n + arg->m + arg->ne;
    int refused = 0;
    double z[256], v[512];
    if (nz > 256 || arg->nv > 512) return -1;
    for (int i = 0; i < arg->N; i++) {
        if (!SERVES(i)) continue;
        DESIGN_OF(i, arg->nv);
        memcpy(z, arg->X + i * arg->n, arg->n * sizeof(double));
        memcpy(z + arg->n, arg->Up + i * arg->m, arg->m * sizeof(double));
        if (arg->ne) memcpy(z + arg->n + arg->m, arg->Ex + i * arg->ne, arg->ne * sizeof(double));
        plan_rows(nz, nv, nd, arg->m, z, z + arg->n, WT, v);
        int ok = in_box(0, nv, v, centre, half);
        int solved = 0;  /* counted as a QP's */
        if (!ok) {
            memcpy(arg->Zout + i * nz, z, nz * sizeof(double));
            int64_t info[2];
            double ly = 0.0;
            if (arg->M) {  /* its QP here; Python's only where it fails (or is softened) */
                QP_OF(i);
                solved = qp_row(&qd_, z, NULL, NULL, arg->act + i * arg->as, v, info,
                                arg->soft ? &ly : NULL) && !(arg->soft && ly > arg->penalty);
            }
            if (!solved) {
                arg->rej[refused++] = i;
                continue;
            }
        }
        memcpy(arg->plans + i * arg->ps, v, nd * sizeof(double));
        for (int j = 0; j < arg->m; j++) arg->U[i * arg->m + j] = z[arg->n + j] + v[j];
        arg->counts[3 * i + solved]++;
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
 * written: the caller solves that row another way. With lamy, a solved row also gets
 * lamy[i], the largest |multiplier| of its active bounds from row ny0 on (the state and
 * output bounds: a softened design's test of the exact penalty). Returns the number of
 * failures. */
/* One row of k_mpc_qp: z (nz), the first increment's bounds lo0/hi0 (m each) or NULL,
 * the warm start act (nv) or NULL. On success the plan (nd), info (iterations, active
 * bounds), act and, with lamy, the largest state/output multiplier are written and 1 is
 * returned; otherwise nothing is written and 0 is returned. */
static int qp_row(const struct qp_design *q, const double *z, const double *lo0,
                  const double *hi0, int8_t *act, double *plan, int64_t *info, double *lamy) {
    double v0[512], v[512], dv[512], bl[512], bh[512], lam[QP_MAXA], r[QP_MAXA];
    double y[QP_MAXA], l[QP_MAXA], L[QP_MAXA * QP_MAXA];
    int W[QP_MAXA], sg[QP_MAXA];
    int8_t in[512];
    affine(q->nz, q->nv, z, q->WT, v0);
    memcpy(bl, q->lo, q->nv * sizeof(double));
    memcpy(bh, q->hi, q->nv * sizeof(double));
    int ok = 1, done = 0, a = 0, it = 0;
    if (lo0)
        for (int c = 0; c < q->m; c++) {
            bl[c] = lo0[c];
            bh[c] = hi0[c];
        }
    for (int c = 0; c < q->m; c++) if (!(bl[c] <= bh[c])) ok = 0;  /* empty (or NaN) */
    for (int j = 0; j < q->nv; j++) if (v0[j] != v0[j]) ok = 0;
    if (ok && act) {  /* the warm start, if dual feasible */
        for (int j = 0; j < q->nv && a < QP_MAXA; j++)
            if (act[j]) { W[a] = j; sg[a++] = act[j]; }
        if (a && chol_factor(a, W, q->nv, q->M, L)) {
            multipliers(a, W, sg, L, v0, bl, bh, y, lam);
            for (int p = 0; p < a; p++) if (sg[p] * lam[p] < 0.0) a = 0;
        } else {
            a = 0;
        }
    }
    memset(in, 0, (size_t)q->nv);
    for (int p = 0; p < a; p++) in[W[p]] = 1;
    for (int j = 0; j < q->nv; j++) {
        double s = v0[j];
        for (int p = 0; p < a; p++) s -= q->M[j * q->nv + W[p]] * lam[p];
        v[j] = s;
    }
    while (ok && it < q->maxit) {
        int add = -1, asg = 0;
        double worst = 1e-9;
        for (int j = 0; j < q->nv; j++) {
            if (in[j]) continue;
            if (v[j] - bh[j] > worst) { worst = v[j] - bh[j]; add = j; asg = 1; }
            if (bl[j] - v[j] > worst) { worst = bl[j] - v[j]; add = j; asg = -1; }
        }
        if (add < 0) { done = 1; break; }
        double mu = 0.0;
        for (;;) {  /* raise the new multiplier, dropping bounds whose multiplier hits 0 */
            it++;
            /* l = L^-1 M[W, add], r = -asg M[W, W]^-1 M[W, add], schur the pivot */
            double schur = q->M[add * q->nv + add];
            if (a) {
                for (int p = 0; p < a; p++) y[p] = q->M[W[p] * q->nv + add];
                chol_fwd(a, L, y, l);
                chol_bwd(a, L, l, r);
                for (int p = 0; p < a; p++) r[p] = -asg * r[p];
                for (int p = 0; p < a; p++) schur -= l[p] * l[p];
            }
            const double viol = asg * (v[add] - (asg > 0 ? bh[add] : bl[add]));
            const int full = schur > 1e-12 * q->M[add * q->nv + add];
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
            for (int j = 0; j < q->nv; j++) {
                double s = q->M[j * q->nv + add] * asg;
                for (int p = 0; p < a; p++) s += q->M[j * q->nv + W[p]] * r[p];
                dv[j] = s;
            }
            for (int j = 0; j < q->nv; j++) v[j] -= dv[j] * t;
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
            if (a && !chol_factor(a, W, q->nv, q->M, L)) { ok = 0; break; }
            if (it >= q->maxit) { ok = 0; break; }
        }
    }
    if (ok && done) {  /* the multipliers and v afresh from the final active set */
        if (a) {
            if (chol_factor(a, W, q->nv, q->M, L)) multipliers(a, W, sg, L, v0, bl, bh, y, lam);
            else ok = 0;
        }
        for (int j = 0; ok && j < q->nv; j++) {
            double s = v0[j];
            for (int p = 0; p < a; p++) s -= q->M[j * q->nv + W[p]] * lam[p];
            v[j] = s;
            if (v[j] - bh[j] > 1e-7 || bl[j] - v[j] > 1e-7) ok = 0;
        }
    }    if (!(ok && done)) return 0;
    memcpy(plan, v, q->nd * sizeof(double));
    info[0] = it;
    info[1] = a;
    if (lamy) {  /* the largest multiplier of a bound from row ny0 on */
        double big = 0.0;
        for (int p = 0; p < a; p++)
            if (W[p] >= q->ny0 && fabs(lam[p]) > big) big = fabs(lam[p]);
        *lamy = big;
    }
    if (act) {
        memset(act, 0, q->nv);
        for (int p = 0; p < a; p++) act[W[p]] = (int8_t)sg[p];
    }
    return 1;
}

int k_mpc_qp(const struct k_mpc_qp_args *arg) {
    int failed = 0;
    if (arg->nz > 256 || arg->nv > 512 || arg->nv < 0) return -1;
    const struct qp_design q = {arg->nz, arg->nv, arg->nd, arg->m, arg->maxit, arg->ny0,
                                arg->WT, arg->M, arg->lo, arg->hi};
    for (int row = 0; row < arg->k; row++) {
        const int64_t i = arg->rows[row];
        if (qp_row(&q, arg->Z + i * arg->nz, arg->lo0 ? arg->lo0 + i * arg->m : NULL,
                   arg->hi0 ? arg->hi0 + i * arg->m : NULL,
                   arg->act ? arg->act + i * arg->nv : NULL, arg->plans + i * arg->nd,
                   arg->info + 2 * i, arg->lamy ? arg->lamy + i : NULL)) {
            arg->status[i] = 1;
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
 * many were refused (-1 if the sizes exceed the stack buffers). Tuning groups as
 * k_mpc_select's (group, woff, voff, nvg, ndg, ps), each group with its own KT, AT, BT
 * and bounds (group g's at entries g n m, g n n, g m n and g m). With prj (and nproj)
 * the instances whose input was projected are appended to prj[nproj[0]++]. */
CLONES int k_tube_select(const struct k_tube_select_args *arg) {
    const int nz = arg->n + arg->m + arg->ndist, n = arg->n, m = arg->m;
    int refused = 0;
    double z[256], v[512], ke[64], ulo[64], uhi[64], zn[64];
    if (nz > 256 || 2 * arg->nd > 512 || m > 64 || n > 64) return -1;
    for (int i = 0; i < arg->N; i++) {
        if (!SERVES(i)) continue;
        DESIGN_OF(i, 2 * arg->nd);
        (void)nv;  /* 2 nd: the tube's nominal MPC has no rows that test u_prev */
        /* a group's own gain, model and bounds (entries n m, n n, m n and m apart) */
        const int64_t gm = arg->group ? g_ : 0;
        const double *KT = arg->KT + gm * n * m, *AT = arg->AT + gm * n * n;
        const double *BT = arg->BT + gm * m * n;
        const double *u_min = arg->u_min + gm * m, *u_max = arg->u_max + gm * m;
        const double *du_min = arg->du_min + gm * m, *du_max = arg->du_max + gm * m;
        const double *x = arg->X + i * n, *up = arg->Up + i * m;
        double *zi = arg->Zs + i * n, *vi = arg->Vs + i * m;
        for (int j = 0; j < m; j++) ke[j] = 0.0;
        for (int q = 0; q < n; q++) {
            const double e = x[q] - zi[q];
            for (int j = 0; j < m; j++) ke[j] += e * KT[q * m + j];
        }
        memcpy(z, zi, n * sizeof(double));
        memcpy(z + n, vi, m * sizeof(double));
        if (arg->ndist) memcpy(z + n + m, arg->D + i * arg->ndist, arg->ndist * sizeof(double));
        plan_rows(nz, 2 * nd, nd, m, z, z + n, WT, v);
        int ok = in_box(m, 2 * nd, v, centre, half);
        /* the first increment against the exact bounds of u_k = v_k + K e_k */
        double lo0[64], hi0[64];
        for (int j = 0; j < m; j++) {
            ulo[j] = nmax(u_min[j], up[j] + du_min[j]);
            uhi[j] = nmin(u_max[j], up[j] + du_max[j]);
            hi0[j] = uhi[j] - ke[j] - vi[j];
            lo0[j] = nmin(ulo[j] - ke[j] - vi[j], hi0[j]);
            if (ok) ok = fabs(v[j] - 0.5 * (lo0[j] + hi0[j])) <= 0.5 * (hi0[j] - lo0[j]) + 1e-9;
        }
        int solved = 0;  /* counted as a QP's */
        if (!ok) {
            int64_t info[2];
            if (arg->M) {  /* the nominal QP here; Python's only where it fails */
                QP_OF(i);
                solved = qp_row(&qd_, z, lo0, hi0, arg->act + i * arg->as, v, info, NULL);
            }
            if (!solved) {
                arg->rej[refused++] = i;
                continue;
            }
        }
        memcpy(arg->plans + i * arg->ps, v, nd * sizeof(double));
        int o = 0;
        for (int j = 0; j < m; j++) {
            vi[j] = z[n + j] + v[j];  /* the nominal input V */
            const double u = vi[j] + ke[j];
            o |= (u < ulo[j] - 1e-12) || (u > uhi[j] + 1e-12);
            arg->U[i * m + j] = u;
        }
        if (o)
            for (int j = 0; j < m; j++) arg->U[i * m + j] = nmin(nmax(arg->U[i * m + j], ulo[j]), uhi[j]);
        arg->projected[i] += o;
        if (o && arg->prj) arg->prj[arg->nproj[0]++] = i;  /* for a caller that logs them */
        arg->counts[3 * i + solved]++;
        /* z+ = A z + B V (+ E d) */
        for (int c = 0; c < n; c++) zn[c] = 0.0;
        for (int q = 0; q < n; q++)
            for (int c = 0; c < n; c++) zn[c] += z[q] * AT[q * n + c];
        for (int q = 0; q < m; q++)
            for (int c = 0; c < n; c++) zn[c] += vi[q] * BT[q * n + c];
        for (int q = 0; q < arg->ndist; q++)
            for (int c = 0; c < n; c++) zn[c] += z[n + m + q] * arg->ET[q * n + c];
        /* flushed to 0 below TINY, as components.control.tube does (subnormals are slow) */
        for (int c = 0; c < n; c++) zi[c] = fabs(zn[c]) < TINY ? 0.0 : zn[c];
        for (int j = 0; j < m; j++)
            if (fabs(vi[j]) < TINY) vi[j] = 0.0;
    }
    return refused;
}
