/* One round of a HybridFamily's sampled edges for all instances
 * (automaton.family.HybridFamily.settle, whose numpy loop is the reference).
 *
 * Edges are visited in firing order ``order`` (priority, then declaration). For
 * instance i in mode mode[i], an edge e with src[e] == mode[i] and a guard
 * (gidx[e] >= 0: row gidx[e] of the guard values G, NG x N) has
 * phi = dir[e] * g - hyst[e]; phi <= 0 arms the edge again (armed, E x N, in
 * place); it fires when phi > 0, it is armed and, with dwell[e] > 0, the
 * instance has been dwell[e] in its mode. A timed edge (gidx[e] < 0) fires when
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
 * G[row[r], i] = max over columns lo[r] <= j < hi[r] of |X_r[i, j]| - offset[r], with X_r
 * the (N x k[r]) array starting at entry off[r] of Xn. A NaN entry gives NaN. */
static void norm_rows(int N, int NR, const int64_t *row, const double *Xn, const int64_t *off,
                      const int64_t *k, const int64_t *lo, const int64_t *hi,
                      const double *offset, double *G) {
    for (int r = 0; r < NR; r++) {
        const double *X = Xn + off[r];
        double *g = G + row[r] * N;
        for (int i = 0; i < N; i++) {
            const double *x = X + i * k[r];
            double m = -INFINITY;
            for (int64_t j = lo[r]; j < hi[r]; j++) {
                const double v = fabs(x[j]);
                m = (v != v || v > m) ? v : m;  /* numpy's max: NaN wins */
            }
            g[i] = m - offset[r];
        }
    }
}

static int family_round(int N, int E, const int64_t *order, const int64_t *src,
                        const int64_t *dst, const double *dir, const double *hyst,
                        const double *dwell, const int64_t *gidx, const double *G,
                        int64_t *mode, uint8_t *armed, double *t_entry, int64_t *jump_count,
                        int64_t *fired, int64_t *nfire, double t) {
    int count = 0;
    for (int i = 0; i < N; i++) {
        fired[i] = -1;
        for (int q = 0; q < E; q++) {
            const int64_t e = order[q];
            if (src[e] != mode[i]) continue;
            uint8_t *a = armed + e * N + i;
            int fire;
            if (gidx[e] < 0) {
                fire = *a;
            } else {
                const double g = G[gidx[e] * N + i];
                const double phi = (dir[e] == 1.0 && hyst[e] == 0.0) ? g : dir[e] * g - hyst[e];
                if (isnan(phi)) return -1;
                if (!(phi > 0.0)) *a = 1;
                fire = phi > 0.0 && *a;
            }
            if (fire && dwell[e] > 0.0) fire = t - t_entry[i] >= dwell[e] - 1e-12;
            if (fire) {
                fired[i] = e;
                count++;
                break;
            }
        }
    }
    for (int e = 0; e < E; e++) nfire[e] = 0;
    for (int i = 0; count && i < N; i++) {
        const int64_t e = fired[i];
        if (e < 0) continue;
        mode[i] = dst[e];
        t_entry[i] = t;
        jump_count[i]++;
        for (int q = 0; q < E; q++) armed[q * N + i] = q != e;
        nfire[e]++;
    }
    return count;
}

/* The entry point: the arguments above by name (family_args.h, generated from
 * automaton.native.FAMILY_ROUND); the norm rows of G are computed first. */
int k_family_round(const struct k_family_round_args *a) {
    norm_rows(a->N, a->NR, a->row, a->Xn, a->off, a->k, a->lo, a->hi, a->offset, a->G);
    return family_round(a->N, a->E, a->order, a->src, a->dst, a->dir, a->hyst, a->dwell,
                        a->gidx, a->G, a->mode, a->armed, a->t_entry, a->jump_count, a->fired,
                        a->nfire, a->t);
}
