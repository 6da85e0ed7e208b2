/* Mass 1 of a dual-mass oscillator split in two FMUs (with fmus/models/coupling):
 * a mass on a spring to the wall driven by the force F the coupling exerts on it,
 * m x'' = F - k x - d x'; outputs x, v and the acceleration a (which depends
 * directly on F). Its initial position is calculated during initialisation:
 * x_start, or with steady = 1 the rest position under the connected force,
 * x = F / k (v = 0), so the initial values depend on the input. omega = sqrt(k / m)
 * is a calculated parameter. */
#include <math.h>

#include "store.h"

void model_calc(Store *s) {
    double *r = s->r;
    if (s->mode == M_INIT) {
        r[R_x] = r[R_steady] != 0.0 ? r[R_F] / r[R_k] : r[R_x_start];
        r[R_v] = r[R_steady] != 0.0 ? 0.0 : r[R_v_start];
    }
    r[R_omega] = sqrt(r[R_k] / r[R_m]);
    r[R_der_x_] = r[R_v];
    r[R_der_v_] = (r[R_F] - r[R_k] * r[R_x] - r[R_d] * r[R_v]) / r[R_m];
    r[R_a] = r[R_der_v_];
}
void model_z(Store *s, double *z) { (void)s; (void)z; }
double model_next_time(const Store *s) { (void)s; return -1.0; }
void model_event(Store *s) { (void)s; }
int model_step(Store *s, double h) { return cs_euler(s, h, s->r[R_h_fixed]); }
