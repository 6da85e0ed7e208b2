/* The fleet plant's step for all agents in one call: the compiled twin of
 * components.quadrotor.plant.FleetRK4, on the quadrotor FMU's own model (model.c's
 * RK4, components/quadrotor/native). Its fields by name (quadfleet_args.h, generated
 * from components/quadrotor/plant.py): N agents, row-major x (N, 12), f_t (N), tau,
 * noise, dist (N, 3), advanced by `substeps` RK4 sub-steps over h from x_in into x_out;
 * params are m Ixx Iyy Izz l C t_max g. Returns how many state entries are not finite. */
#include <math.h>
#include <string.h>

#include "model.h"
#include "quadfleet_args.h"

int k_fleet_step(const struct k_fleet_step_args *arg) {
    ModelState s;
    int bad = 0;
    model_defaults(&s);
    memcpy(s.p, arg->params, 8 * sizeof(double));  /* m Ixx Iyy Izz l C t_max g */
    for (int a = 0; a < arg->n; a++) {
        double *x = arg->x_out + NX * a;
        memcpy(x, arg->x_in + NX * a, NX * sizeof(double));
        memcpy(&s.u[4], arg->noise + 3 * a, 3 * sizeof(double));
        memcpy(&s.u[7], arg->dist + 3 * a, 3 * sizeof(double));
        model_rk4(&s, x, arg->f_t[a], arg->tau + 3 * a, arg->substeps, arg->h / arg->substeps);
        for (int i = 0; i < NX; i++) bad += !isfinite(x[i]);
    }
    return bad;
}
