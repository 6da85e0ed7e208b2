/* Mass 2 of a dual-mass oscillator split in two FMUs (with fmus/models/mass) and
 * the spring-damper between the masses: from the position x1 and velocity v1 of
 * mass 1 it computes the force on mass 1, F = c (x2 - x1) + dc (v2 - v1) (direct
 * feedthrough), and moves mass 2 under -F and its own spring to the wall,
 * m2 x2'' = -F - k2 x2 - d2 x2'. */
#include "store.h"

void model_calc(Store *s) {
    double *r = s->r;
    r[R_F] = r[R_c] * (r[R_x2] - r[R_x1]) + r[R_dc] * (r[R_v2] - r[R_v1]);
    r[R_der_x2_] = r[R_v2];
    r[R_der_v2_] = (-r[R_F] - r[R_k2] * r[R_x2] - r[R_d2] * r[R_v2]) / r[R_m2];
}
void model_z(Store *s, double *z) { (void)s; (void)z; }
double model_next_time(const Store *s) { (void)s; return -1.0; }
void model_event(Store *s) { (void)s; }
int model_step(Store *s, double h) { return cs_euler(s, h, s->r[R_h_fixed]); }
