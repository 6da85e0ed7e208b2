/* The fleet plant's step for all agents in one call: the compiled twin of
 * components.quadrotor.plant.FleetRK4, on the quadrotor FMU's model (the right-hand side
 * and RK4 sub-steps of model.c, components/quadrotor/native, written operation for
 * operation alike) with the agents taken LANES at a time, one lane per agent, so that
 * each line of arithmetic is one loop over the lanes the compiler vectorises. Its fields
 * by name (quadfleet_args.h, generated from components/quadrotor/plant.py): N agents,
 * row-major x (N, 12), f_t (N), tau, noise, dist (N, 3), advanced by `substeps` RK4
 * sub-steps over h from x_in into x_out; params are m Ixx Iyy Izz l C t_max g. Returns
 * how many state entries are not finite. */
#include <math.h>
#include <string.h>

#include "model.h"
#include "quadfleet_args.h"
#include "trig_lanes.h"

/* The lanes' inputs held over the step: f_t / m, tau, noise, dist. */
struct lane_in {
    double a[LANES], tau[3][LANES], noise[3][LANES], dist[3][LANES];
};

/* model.c's deriv for every lane (eqs. (12)-(17) with the noise and disturbance). */
static inline void deriv_lanes(const double *p, const struct lane_in *in,
                               double (*x)[LANES], double (*dx)[LANES]) {
    double s[3][LANES], c[3][LANES];
    sincos_lanes(3, (const double (*)[LANES])(x + 6), s, c);
    const double Ix = p[P_IXX], Iy = p[P_IYY], Iz = p[P_IZZ], g = p[P_G];
    for (int l = 0; l < LANES; l++) {
        const double cph = c[0][l], cth = c[1][l], cps = c[2][l];
        const double sph = s[0][l], sth = s[1][l], sps = s[2][l];
        const double a = in->a[l];
        const double sth_cph_a = sth * cph * a, sph_a = sph * a;
        dx[0][l] = x[3][l]; dx[1][l] = x[4][l]; dx[2][l] = x[5][l];
        dx[3][l] = cps * sth_cph_a + sps * sph_a + in->dist[0][l];
        dx[4][l] = sps * sth_cph_a - cps * sph_a + in->dist[1][l];
        dx[5][l] = cth * cph * a - g + in->dist[2][l];
        dx[6][l] = x[9][l]; dx[7][l] = x[10][l]; dx[8][l] = x[11][l];
        dx[9][l] = (in->tau[0][l] + (Iy - Iz) * x[10][l] * x[11][l]) / Ix + in->noise[0][l];
        dx[10][l] = (in->tau[1][l] + (Iz - Ix) * x[9][l] * x[11][l]) / Iy + in->noise[1][l];
        dx[11][l] = (in->tau[2][l] + (Ix - Iy) * x[10][l] * x[9][l]) / Iz + in->noise[2][l];
    }
}

CLONES int k_fleet_step(const struct k_fleet_step_args *arg) {
    const double *p = arg->params;  /* m Ixx Iyy Izz l C t_max g, model.h's order */
    const double hs = arg->h / arg->substeps;
    int bad = 0;
    for (int a0 = 0; a0 < arg->n; a0 += LANES) {
        const int nl = arg->n - a0 < LANES ? arg->n - a0 : LANES;
        /* the lanes past the fleet's end hold zeros (computed, never stored) */
        double x[NX][LANES] = {{0.0}}, xt[NX][LANES];
        double k1[NX][LANES], k2[NX][LANES], k3[NX][LANES], k4[NX][LANES];
        struct lane_in in;
        memset(&in, 0, sizeof(in));
        for (int l = 0; l < nl; l++) {
            const int a = a0 + l;
            for (int i = 0; i < NX; i++) x[i][l] = arg->x_in[NX * a + i];
            in.a[l] = arg->f_t[a] / p[P_M];
            for (int j = 0; j < 3; j++) {
                in.tau[j][l] = arg->tau[3 * a + j];
                in.noise[j][l] = arg->noise[3 * a + j];
                in.dist[j][l] = arg->dist[3 * a + j];
            }
        }
        for (int k = 0; k < arg->substeps; k++) {  /* model.c's model_rk4 */
            deriv_lanes(p, &in, x, k1);
            for (int i = 0; i < NX; i++)
                for (int l = 0; l < LANES; l++) xt[i][l] = x[i][l] + (0.5 * hs) * k1[i][l];
            deriv_lanes(p, &in, xt, k2);
            for (int i = 0; i < NX; i++)
                for (int l = 0; l < LANES; l++) xt[i][l] = x[i][l] + (0.5 * hs) * k2[i][l];
            deriv_lanes(p, &in, xt, k3);
            for (int i = 0; i < NX; i++)
                for (int l = 0; l < LANES; l++) xt[i][l] = x[i][l] + hs * k3[i][l];
            deriv_lanes(p, &in, xt, k4);
            for (int i = 0; i < NX; i++)
                for (int l = 0; l < LANES; l++)
                    x[i][l] = x[i][l] + (hs / 6.0) *
                              (k1[i][l] + 2.0 * (k2[i][l] + k3[i][l]) + k4[i][l]);
        }
        double nan = 0.0;  /* NaN when an entry is not finite (x * 0), as chain.c checks */
        for (int i = 0; i < NX; i++)
            for (int l = 0; l < LANES; l++) nan += x[i][l] * 0.0;
        for (int l = 0; l < nl; l++) {
            double *out = arg->x_out + NX * (a0 + l);
            for (int i = 0; i < NX; i++) out[i] = x[i][l];
        }
        if (nan != 0.0)
            for (int l = 0; l < nl; l++)
                for (int i = 0; i < NX; i++) bad += !isfinite(x[i][l]);
    }
    return bad;
}
