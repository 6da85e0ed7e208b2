/* Bouncing ball: h' = v, v' = -g; at the state event h = 0 with v < 0 the
 * velocity is reversed and scaled by e; below v_min the ball rests. Model
 * exchange, and co-simulation by whole Euler steps of h_fixed. */
#include "store.h"

void model_calc(Store *s) {
    s->r[R_der_h] = s->r[R_v];
    s->r[R_der_v] = s->b[B_resting] ? 0.0 : -s->r[R_g];
}

void model_z(Store *s, double *z) { z[0] = s->b[B_resting] ? 1.0 : s->r[R_h]; }

double model_next_time(const Store *s) { (void)s; return -1.0; }
void model_event(Store *s) {
    if (s->r[R_h] <= 0.0 && s->r[R_v] < 0.0) {
        s->r[R_h] = 0.0;
        s->r[R_v] = -s->r[R_e] * s->r[R_v];
        s->i[I_bounces] += 1;
        if (s->r[R_v] < s->r[R_v_min]) {
            s->r[R_v] = 0.0;
            s->b[B_resting] = 1;
        }
    }
}

int model_step(Store *s, double h) { return cs_euler(s, h, s->r[R_h_fixed]); }
