/* The consensus law of a formation, all instances in one call: the compiled
 * twin of components.formation.consensus.ConsensusKernel.
 * Each entry point reads the fields of its struct (consensus_args.h, generated from the
 * declaration beside the block); the block's numpy path is the reference and the
 * fallback (tests/components/test_kernels.py checks that both agree). */
#include <math.h>
#include <stdint.h>

#include "consensus_args.h"

/* components.formation.consensus.ConsensusLaw.output: the formation law through
 * padded neighbour lists (row i: neighbours nbr[i, :dmax], weights w, padding
 * with weight 0). With e = p - offset - r_p and de = v - r_v:
 * Ge = gdiag e - A e, Gde likewise; acc = -k1 Ge - k2 Gde + ff, ff = a_hat for
 * followers and the reference acceleration for leaders.
 * p = [k1, k2]; out: acc (N x 3), Z = [Ge, Gde] (N x 6), ff (N x 3). */
int k_consensus_output(const struct k_consensus_output_args *arg) {
    const double k1 = arg->p[0], k2 = arg->p[1];
    for (int i = 0; i < arg->N; i++) {
        double ae[3] = {0, 0, 0}, ade[3] = {0, 0, 0};
        for (int q = 0; q < arg->dmax; q++) {
            const int64_t j = arg->nbr[i * arg->dmax + q];
            const double wq = arg->w[i * arg->dmax + q];
            const double *xj = arg->state + 12 * j;
            for (int c = 0; c < 3; c++) {
                ae[c] += wq * (xj[c] - arg->offsets[3 * j + c] - arg->ref[c]);
                ade[c] += wq * (xj[3 + c] - arg->ref[3 + c]);
            }
        }
        const double *xi = arg->state + 12 * i;
        for (int c = 0; c < 3; c++) {
            const double e = xi[c] - arg->offsets[3 * i + c] - arg->ref[c], de = xi[3 + c] - arg->ref[3 + c];
            const double ge = arg->gdiag[i] * e - ae[c], gde = arg->gdiag[i] * de - ade[c];
            const double f = arg->leader[i] ? arg->ref[6 + c] : arg->a_hat[3 * i + c];
            arg->Z[6 * i + c] = ge;
            arg->Z[6 * i + 3 + c] = gde;
            arg->ff[3 * i + c] = f;
            arg->acc[3 * i + c] = -k1 * ge - k2 * gde + f;
        }
    }
    return 0;
}

/* components.formation.consensus.ConsensusLaw.do_step: the distributed estimate
 * of the leader's acceleration, a_hat += gamma h (A a_hat - deg a_hat + b (r_a - a_hat)).
 * p = [gamma * h]; ref_acc (3,); deg and b (N,). Writes a_out. */
int k_consensus_estimator(const struct k_consensus_estimator_args *arg) {
    for (int i = 0; i < arg->N; i++) {
        double s[3] = {0, 0, 0};
        for (int q = 0; q < arg->dmax; q++) {
            const int64_t j = arg->nbr[i * arg->dmax + q];
            for (int c = 0; c < 3; c++) s[c] += arg->w[i * arg->dmax + q] * arg->a_hat[3 * j + c];
        }
        for (int c = 0; c < 3; c++) {
            const double a = arg->a_hat[3 * i + c];
            arg->a_out[3 * i + c] = a + arg->p[0] * (s[c] - arg->deg[i] * a + arg->b[i] * (arg->ref_acc[c] - a));
        }
    }
    return 0;
}

