/* Bouncing ball for FMI 3.0 co-simulation with Event Mode: h' = v, v' = -g, integrated
 * by RK4 sub-steps of h_int (exact for this flight, whose height is a quadratic in time);
 * an impact (h reaching 0 while falling) is located inside its sub-step by regula falsi
 * (Illinois) on the sub-step's length to a bracket of 1e-14 s, the state put on the
 * bracket's far side (h <= 0). The impact reverses and scales the velocity by e; below
 * v_min the ball rests.
 *
 * With eventModeUsed and earlyReturnAllowed, doStep returns at the impact with
 * eventHandlingNeeded (earlyReturn when it lies before the end of the step) and
 * fmi3UpdateDiscreteStates takes it; otherwise doStep takes it itself and goes on.
 *
 * Intermediate update: given the importer's callback, the FMU calls it at the start of
 * every doStep and at the end of every accepted sub-step and at every impact (before it
 * is taken), h and v readable there. With earlyReturnAllowed the importer may ask for an
 * early return at a time not before the callback's: the FMU integrates up to that time
 * (its sub-steps cut to end there) and returns; an impact before it still comes first. */
#include <math.h>
#include <stdio.h>

#include "store.h"

void model_calc(Store *s) { (void)s; }
void model_z(Store *s, double *z) { (void)s; (void)z; }
double model_next_time(const Store *s) { (void)s; return -1.0; }

static int at_impact(const Store *s) {
    return !s->b[B_resting] && s->r[R_h] <= 0.0 && s->r[R_v] < 0.0;
}

void model_event(Store *s) {
    if (!at_impact(s)) return;
    s->r[R_h] = 0.0;
    s->r[R_v] = -s->r[R_e] * s->r[R_v];
    s->i[I_bounces] += 1;
    if (s->r[R_v] < s->r[R_v_min]) {
        s->r[R_v] = 0.0;
        s->b[B_resting] = 1;
    }
}

/* One RK4 step of (h, v)' = (v, -g) of length dt. */
static void rk4(double g, double h, double v, double dt, double *h1, double *v1) {
    double k1h = v, k2h = v - 0.5 * dt * g, k3h = v - 0.5 * dt * g, k4h = v - dt * g;
    *h1 = h + dt / 6.0 * (k1h + 2.0 * k2h + 2.0 * k3h + k4h);
    *v1 = v + dt / 6.0 * (-g - 2.0 * g - 2.0 * g - g);
}

/* The impact inside a sub-step of length dt that starts above ground (h > 0) and ends
 * at or below it: the far end of the final bracket, where h <= 0. */
static double locate(double g, double h, double v, double dt, double tol) {
    double a = 0.0, b = dt, fa = -h, fb, h1, v1;
    rk4(g, h, v, dt, &h1, &v1);
    fb = -h1;  /* > = 0: the impact lies in (a, b] */
    int side = 0;
    for (int it = 0; it < 200 && b - a > tol; it++) {
        double c = it < 60 ? b - fb * (b - a) / (fb - fa) : 0.5 * (a + b);
        if (!(a < c && c < b)) c = 0.5 * (a + b);
        if (!(a < c && c < b)) break;
        rk4(g, h, v, c, &h1, &v1);
        double fc = -h1;
        if (fc >= 0.0) {
            b = c; fb = fc;
            if (side == 1) fa *= 0.5;
            side = 1;
        } else {
            a = c; fa = fc;
            if (side == -1) fb *= 0.5;
            side = -1;
        }
    }
    return b;
}

/* The importer's intermediate update at s->t: an early return it asks for moves the
 * step's end t_stop back (never before s->t); 1 when the step ends now. */
static int intermediate(Store *s, double *t_stop, double eps) {
#if HAS_INTERMEDIATE
    double tr = s->t;
    int rc = fmu_intermediate(s, &tr);
    if (rc < 0) return 0;  /* no callback given */
    s->i[I_updates] += 1;
    if (rc == 1) *t_stop = fmin(*t_stop, fmax(tr, s->t));
    return *t_stop <= s->t + eps;
#else
    (void)s; (void)t_stop; (void)eps;
    return 0;
#endif
}

int model_step(Store *s, double h) {
    double t_end = s->t + h, t_stop = t_end, g = s->r[R_g];
    double eps = 1e-13 * fmax(1.0, fabs(t_end));
    int stop = s->event_mode && s->early_return;
    if (at_impact(s)) {  /* an impact at the start, not yet taken */
        if (stop) return 4;
        model_event(s);
    }
    int done = intermediate(s, &t_stop, eps);
    while (!done && s->t < t_stop - eps) {
        if (s->b[B_resting]) break;
        double dt = fmin(s->r[R_h_int], t_stop - s->t), h1, v1;
        rk4(g, s->r[R_h], s->r[R_v], dt, &h1, &v1);
        if (h1 <= 0.0 && s->r[R_h] > 0.0) {
            double tau = locate(g, s->r[R_h], s->r[R_v], dt, 1e-14 * fmax(1.0, fabs(s->t)));
            rk4(g, s->r[R_h], s->r[R_v], tau, &s->r[R_h], &s->r[R_v]);
            s->t += tau;
            done = intermediate(s, &t_stop, eps);
            if (stop) return 4;
            model_event(s);
            continue;
        }
        s->r[R_h] = h1;
        s->r[R_v] = v1;
        s->t += dt;
        if (!isfinite(s->r[R_h])) {
            snprintf(s->msg, sizeof(s->msg), "the state is not finite");
            return 2;
        }
        done = intermediate(s, &t_stop, eps);
    }
    s->t = t_stop;
    if (t_stop < t_end - eps) {  /* the importer's early return */
        s->i[I_returns] += 1;
        return 5;
    }
    return 0;
}
