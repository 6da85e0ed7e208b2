/* A mass on a spring, named as Modelica tools name variables (body.x, der(body.v),
 * f.u[1], ...; the C names replace every other character by '_'):
 * x' = v, m v' = -k x - d v + u1 + u2; sensor.y[1] = x + D u1 (direct
 * feedthrough), sensor.y[2] = v. Co-simulation by whole Euler steps of 'h fixed'. */
#include "store.h"

void model_calc(Store *s) {
    double *r = s->r;
    r[R_der_body_x_] = r[R_body_v];
    r[R_der_body_v_] = (-r[R_spring_k] * r[R_body_x] - r[R_damper_d] * r[R_body_v]
                        + r[R_f_u_1_] + r[R_f_u_2_]) / r[R_body_m];
    r[R_sensor_y_1_] = r[R_body_x] + r[R_feedthrough_D] * r[R_f_u_1_];
    r[R_sensor_y_2_] = r[R_body_v];
}
void model_z(Store *s, double *z) { (void)s; (void)z; }
double model_next_time(const Store *s) { (void)s; return -1.0; }
void model_event(Store *s) { (void)s; }
int model_step(Store *s, double h) { return cs_euler(s, h, s->r[R__h_fixed_]); }
