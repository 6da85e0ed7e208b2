/* One round of a HybridFamily's sampled edges for all instances
 * (automaton.family.HybridFamily.settle, whose numpy loop is the reference).
 *
 * Edges are visited in firing order ``order`` (priority, then declaration). For
 * instance i in mode mode[i], an edge e with src[e] == mode[i] and a guard
 * (gidx[e] >= 0: row gidx[e] of the guard values G, NG x N) has
 * phi = dir[e] * g - hyst[e, i]; phi <= 0 arms the edge again (armed, E x N, in
 * place); it fires when phi > 0, it is armed and, with dwell[e, i] > 0, the
 * instance has been dwell[e, i] in its mode (hyst and dwell E x N: one per edge and
 * instance). A timed edge (gidx[e] < 0) fires when
 * armed (and the dwell holds). The first edge that fires is the instance's jump
 * this round: fired[i] = e, else -1; later edges are not visited for it.
 * When no guard is NaN the jumps are then taken (HybridFamily._jump's bookkeeping):
 * mode[i] = dst[e], t_entry[i] = t, jump_count[i] += 1, every edge armed again for i
 * but e, and nfire[e] counts the instances that took e. Returns the number of
 * instances that fire, or -1 (nothing taken) if a guard is NaN where its edge
 * applies (the caller reports it). */
#include <math.h>
#include <stdint.h>

#include "family_args.h"

/* Guard rows the round computes itself (automaton.family.InfNormGuard): for r < NR,
 * G[row[r], i] = max over columns lo[r] <= j < hi[r] of |X_r[i, j]| - offset[r, i], with
 * X_r the (N x k[r]) array starting at entry off[r] of Xn (offset NR x N: one per
 * instance). A NaN entry gives NaN. */
static void norm_rows(const struct k_family_round_args *arg) {
    for (int r = 0; r < arg->NR; r++) {
        const double *X = arg->Xn + arg->off[r];
        double *g = arg->G + arg->row[r] * arg->N;
        for (int i = 0; i < arg->N; i++) {
            const double *x = X + i * arg->k[r];
            double m = -INFINITY;
            for (int64_t j = arg->lo[r]; j < arg->hi[r]; j++) {
                const double v = fabs(x[j]);
                m = (v != v || v > m) ? v : m;  /* numpy's max: NaN wins */
            }
            g[i] = m - arg->offset[r * arg->N + i];
        }
    }
}

/* The entry point: its fields by name (family_args.h, generated from
 * automaton.family.FAMILY_ROUND); the norm rows of G are computed first. */
int k_family_round(const struct k_family_round_args *arg) {
    norm_rows(arg);
    int count = 0;
    for (int i = 0; i < arg->N; i++) {
        arg->fired[i] = -1;
        for (int q = 0; q < arg->E; q++) {
            const int64_t e = arg->order[q];
            if (arg->src[e] != arg->mode[i]) continue;
            uint8_t *a = arg->armed + e * arg->N + i;
            int fire;
            if (arg->gidx[e] < 0) {
                fire = *a;
            } else {
                const double g = arg->G[arg->gidx[e] * arg->N + i];
                const double h = arg->hyst[e * arg->N + i];
                const double phi = (arg->dir[e] == 1.0 && h == 0.0) ? g : arg->dir[e] * g - h;
                if (isnan(phi)) return -1;
                if (!(phi > 0.0)) *a = 1;
                fire = phi > 0.0 && *a;
            }
            const double dw = arg->dwell[e * arg->N + i];
            if (fire && dw > 0.0) fire = arg->t - arg->t_entry[i] >= dw - 1e-12;
            if (fire) {
                arg->fired[i] = e;
                count++;
                break;
            }
        }
    }
    for (int e = 0; e < arg->E; e++) arg->nfire[e] = 0;
    for (int i = 0; count && i < arg->N; i++) {
        const int64_t e = arg->fired[i];
        if (e < 0) continue;
        arg->mode[i] = arg->dst[e];
        arg->t_entry[i] = arg->t;
        arg->jump_count[i]++;
        for (int q = 0; q < arg->E; q++) arg->armed[q * arg->N + i] = q != e;
        arg->nfire[e]++;
    }
    return count;
}
