/* A PD law with direct feedthrough:
 * act.f = gain.k[1] ('ref.value' - meas.y[1]) - gain.k[2] meas.y[2]. */
#include "store.h"

void model_calc(Store *s) {
    double *r = s->r;
    r[R_act_f] = r[R_gain_k_1_] * (r[R__ref_value_] - r[R_meas_y_1_])
                 - r[R_gain_k_2_] * r[R_meas_y_2_];
}
void model_z(Store *s, double *z) { (void)s; (void)z; }
double model_next_time(const Store *s) { (void)s; return -1.0; }
void model_event(Store *s) { (void)s; }
int model_step(Store *s, double h) {
    s->t += h;
    return 0;
}
