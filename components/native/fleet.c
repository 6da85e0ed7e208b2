/* The fleet plant's entry point: components/quadrotor/native/model.c's fleet_step (the
 * quadrotor FMU's own model) with its arguments in the named struct of
 * fleet_args.h (generated from the declaration in components/quadrotor/kernel.py). */
#include "model.h"
#include "fleet_args.h"

int k_fleet_step(const struct k_fleet_step_args *a) {
    return fleet_step(a->n, a->substeps, a->h, a->params, a->x_in, a->x_out, a->f_t, a->tau,
                      a->noise, a->dist);
}
