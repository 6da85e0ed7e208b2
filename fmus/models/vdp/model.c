/* Van der Pol oscillator x0' = x1, x1' = mu (1 - x0^2) x1 - x0 + f with a
 * forcing input f. Model exchange, and co-simulation by whole Euler steps of
 * h_fixed. */
#include "store.h"

void model_calc(Store *s) {
    double x0 = s->r[R_x0], x1 = s->r[R_x1];
    s->r[R_der_x0] = x1;
    s->r[R_der_x1] = s->r[R_mu] * (1.0 - x0 * x0) * x1 - x0 + s->r[R_f];
}
void model_z(Store *s, double *z) { (void)s; (void)z; }
double model_next_time(const Store *s) { (void)s; return -1.0; }
void model_event(Store *s) { (void)s; }
int model_step(Store *s, double h) { return cs_euler(s, h, s->r[R_h_fixed]); }
