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
 * Returns the number of instances that fire, or -1 if a guard is NaN where its
 * edge applies (the caller reports it). */
#include <math.h>
#include <stdint.h>

static int family_round(int N, int E, const int64_t *order, const int64_t *src, const double *dir,
                 const double *hyst, const double *dwell, const int64_t *gidx, const double *G,
                 const int64_t *mode, uint8_t *armed, const double *t_entry, int64_t *fired,
                 double t) {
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
    return count;
}

/* The entry point: the parameters above in order as int64 words (t by its address). */
int k_family_round(const int64_t *a) {
    return family_round((int)a[0], (int)a[1], (const int64_t *)(intptr_t)a[2],
                        (const int64_t *)(intptr_t)a[3], (const double *)(intptr_t)a[4],
                        (const double *)(intptr_t)a[5], (const double *)(intptr_t)a[6],
                        (const int64_t *)(intptr_t)a[7], (const double *)(intptr_t)a[8],
                        (const int64_t *)(intptr_t)a[9], (uint8_t *)(intptr_t)a[10],
                        (const double *)(intptr_t)a[11], (int64_t *)(intptr_t)a[12],
                        *(const double *)(intptr_t)a[13]);
}
