/* The baseline of studies/benchmarks/fmu_loop.py: the crane-jacobi system (crane and
 * ctrl, FMI 2.0 co-simulation, Jacobi, the wire ctrl.act.f -> crane.f.u[1] through
 * factor * v + offset) stepped by a plain C loop, as a lean master would: per step one
 * fmi2GetReal of every output of each FMU, the sample recorded, one fmi2SetReal of each
 * FMU's connected inputs, one fmi2DoStep each; every status checked. The FMUs are
 * instantiated and initialised from Python (fmpy); this is only the loop.
 *
 * fns: crane's component, fmi2SetReal, fmi2GetReal, fmi2DoStep, then ctrl's.
 * vrs: addresses of the value-reference arrays: crane outputs, crane input f.u[1],
 * ctrl outputs, ctrl inputs meas.y[1], meas.y[2]. out: (steps + 1) x (nc + nk). */
#include <stddef.h>
#include <stdint.h>

#include "fmu_baseline_args.h"

typedef int (*set_real_t)(void *, const unsigned int *, size_t, const double *);
typedef int (*get_real_t)(void *, const unsigned int *, size_t, double *);
typedef int (*do_step_t)(void *, double, double, int);

int k_crane_jacobi(const struct k_crane_jacobi_args *a) {
    void *cc = (void *)(intptr_t)a->fns[0], *ck = (void *)(intptr_t)a->fns[4];
    set_real_t set_c = (set_real_t)(intptr_t)a->fns[1], set_k = (set_real_t)(intptr_t)a->fns[5];
    get_real_t get_c = (get_real_t)(intptr_t)a->fns[2], get_k = (get_real_t)(intptr_t)a->fns[6];
    do_step_t step_c = (do_step_t)(intptr_t)a->fns[3], step_k = (do_step_t)(intptr_t)a->fns[7];
    const unsigned int *vc_out = (const unsigned int *)(intptr_t)a->vrs[0];
    const unsigned int *vc_in = (const unsigned int *)(intptr_t)a->vrs[1];
    const unsigned int *vk_out = (const unsigned int *)(intptr_t)a->vrs[2];
    const unsigned int *vk_in = (const unsigned int *)(intptr_t)a->vrs[3];
    int nc = a->nc, nk = a->nk, w = nc + nk;
    double uc[1], uk[2];
    for (int64_t k = 0; k <= a->steps; k++) {
        double t = a->t0 + (double)k * a->h;
        double *row = a->out + k * w;
        if (get_c(cc, vc_out, (size_t)nc, row) > 1 || get_k(ck, vk_out, (size_t)nk, row + nc) > 1)
            return -1;
        if (k == a->steps)
            break;
        uc[0] = row[nc + a->ik] * a->factor + a->offset;
        uk[0] = row[a->iy1];
        uk[1] = row[a->iy2];
        if (set_c(cc, vc_in, 1, uc) > 1 || set_k(ck, vk_in, 2, uk) > 1)
            return -1;
        if (step_c(cc, t, a->h, 1) > 1 || step_k(ck, t, a->h, 1) > 1)
            return -1;
    }
    return 0;
}

/* ssp-ring: n vdp FMUs, FMU i's input f from FMU i - 1's output x0 (mod n) through
 * factor * v + offset, Jacobi; per step one fmi2GetReal of both outputs of each FMU into
 * the row, one fmi2SetReal of each input, one fmi2DoStep each.
 * fns: per FMU its component, fmi2SetReal, fmi2GetReal, fmi2DoStep. vrs: addresses of
 * the outputs' value references (x0, x1), then of the input's (f). out: (steps + 1) x 2n. */
#define RING_MAX 64

int k_ring(const struct k_ring_args *a) {
    int n = a->n;
    if (n < 1 || n > RING_MAX)
        return -2;
    void *comp[RING_MAX];
    set_real_t set[RING_MAX];
    get_real_t get[RING_MAX];
    do_step_t step[RING_MAX];
    for (int i = 0; i < n; i++) {
        comp[i] = (void *)(intptr_t)a->fns[4 * i];
        set[i] = (set_real_t)(intptr_t)a->fns[4 * i + 1];
        get[i] = (get_real_t)(intptr_t)a->fns[4 * i + 2];
        step[i] = (do_step_t)(intptr_t)a->fns[4 * i + 3];
    }
    const unsigned int *vo = (const unsigned int *)(intptr_t)a->vrs[0];
    const unsigned int *vi = (const unsigned int *)(intptr_t)a->vrs[1];
    for (int64_t k = 0; k <= a->steps; k++) {
        double t = a->t0 + (double)k * a->h;
        double *row = a->out + k * 2 * n;
        for (int i = 0; i < n; i++)
            if (get[i](comp[i], vo, 2, row + 2 * i) > 1)
                return -1;
        if (k == a->steps)
            break;
        for (int i = 0; i < n; i++) {
            double u = row[2 * (i == 0 ? n - 1 : i - 1)] * a->factor + a->offset;
            if (set[i](comp[i], vi, 1, &u) > 1)
                return -1;
        }
        for (int i = 0; i < n; i++)
            if (step[i](comp[i], t, a->h, 1) > 1)
                return -1;
    }
    return 0;
}
