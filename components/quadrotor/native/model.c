#include "model.h"

#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

void model_defaults(ModelState *s) {
    static const double p0[NP] = {2.0, 0.021667, 0.021667, 0.040, 0.246, 0.016, 8.55, 9.81,
                                  1.0, 1.0, 1.0, 1.0, 0.01, -1.0,
                                  0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0};
    memset(s, 0, sizeof(*s));
    memcpy(s->p, p0, sizeof(p0));
}

void model_start(ModelState *s) {
    memcpy(s->x, &s->p[P_X0], sizeof(s->x));
}

/* Rotor thrusts -> F_T and torques by eqs. (6)-(9), after saturation and efficiency. */
static void wrench(const ModelState *s, double *f, double tau[3]) {
    double T[4];
    for (int i = 0; i < 4; i++) {
        double c = s->u[i];
        c = c < 0.0 ? 0.0 : (c > s->p[P_TMAX] ? s->p[P_TMAX] : c);
        T[i] = s->p[P_ETA1 + i] * c;
    }
    const double l = s->p[P_L], C = s->p[P_C];
    *f = T[0] + T[1] + T[2] + T[3];
    tau[0] = -l * T[1] + l * T[3];
    tau[1] = l * T[0] - l * T[2];
    tau[2] = -C * T[0] + C * T[1] - C * T[2] + C * T[3];
}

/* Eqs. (12)-(17) with the noise and disturbance inputs, as fleet_dynamics in Python. */
static void deriv(const ModelState *s, const double *x, double f_t, const double tau[3],
                  double *dx) {
    const double *p = s->p;
    const double cph = cos(x[6]), cth = cos(x[7]), cps = cos(x[8]);
    const double sph = sin(x[6]), sth = sin(x[7]), sps = sin(x[8]);
    const double a = f_t / p[P_M];
    const double Ix = p[P_IXX], Iy = p[P_IYY], Iz = p[P_IZZ];
    const double sth_cph_a = sth * cph * a, sph_a = sph * a;
    dx[0] = x[3]; dx[1] = x[4]; dx[2] = x[5];
    dx[3] = cps * sth_cph_a + sps * sph_a + s->u[7];
    dx[4] = sps * sth_cph_a - cps * sph_a + s->u[8];
    dx[5] = cth * cph * a - p[P_G] + s->u[9];
    dx[6] = x[9]; dx[7] = x[10]; dx[8] = x[11];
    dx[9] = (tau[0] + (Iy - Iz) * x[10] * x[11]) / Ix + s->u[4];
    dx[10] = (tau[1] + (Iz - Ix) * x[9] * x[11]) / Iy + s->u[5];
    dx[11] = (tau[2] + (Ix - Iy) * x[10] * x[9]) / Iz + s->u[6];
}

/* `steps` RK4 sub-steps of hs from x (in place), wrench held: the Python plant's integrator
 * (also the fleet plant kernel's, components/quadrotor/plant.c). */
void model_rk4(const ModelState *s, double *x, double f_t, const double tau[3], int steps,
                double hs) {
    double k1[NX], k2[NX], k3[NX], k4[NX], xt[NX];
    for (int k = 0; k < steps; k++) {
        deriv(s, x, f_t, tau, k1);
        for (int i = 0; i < NX; i++) xt[i] = x[i] + (0.5 * hs) * k1[i];
        deriv(s, xt, f_t, tau, k2);
        for (int i = 0; i < NX; i++) xt[i] = x[i] + (0.5 * hs) * k2[i];
        deriv(s, xt, f_t, tau, k3);
        for (int i = 0; i < NX; i++) xt[i] = x[i] + hs * k3[i];
        deriv(s, xt, f_t, tau, k4);
        for (int i = 0; i < NX; i++)
            x[i] = x[i] + (hs / 6.0) * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i]);
    }
}

int model_do_step(ModelState *s, double h, char *msg, size_t n) {
    if (s->p[P_FAIL] >= 0.0 && s->t + h > s->p[P_FAIL] + 1e-12) {
        snprintf(msg, n, "deliberate failure: fail_time = %g s reached in the step from t = %g s",
                 s->p[P_FAIL], s->t);
        return 1;
    }
    double f_t, tau[3];
    wrench(s, &f_t, tau);
    int steps = (int)ceil(h / s->p[P_H] - 1e-9);
    if (steps < 1) steps = 1;
    double *x = s->x;
    model_rk4(s, x, f_t, tau, steps, h / steps);
    for (int i = 0; i < NX; i++) {
        if (!isfinite(x[i])) {
            snprintf(msg, n, "the state became non-finite in the step from t = %g s", s->t);
            return 2;
        }
    }
    s->t += h;
    return 0;
}
