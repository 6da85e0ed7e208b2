/* A sawtooth driven by time events: x' = 1, and every `period` seconds a time
 * event resets x to 0 and counts a tick; at stop_time (>= 0) a time event asks
 * the master to terminate. Model exchange only. */
#include <stdio.h>

#include "store.h"

#define EPS 1e-12

void model_calc(Store *s) { s->r[R_der_x] = 1.0; }
void model_z(Store *s, double *z) { (void)s; (void)z; }
int model_step(Store *s, double h) { (void)s; (void)h; return 2; }

double model_next_time(const Store *s) {
    double tick = s->r[R_next_tick], stop = s->r[R_stop_time];
    return stop >= 0 && stop < tick ? stop : tick;
}

void model_event(Store *s) {
    if (s->r[R_next_tick] <= 0.0) {  /* the initial event: schedule the first tick */
        s->r[R_next_tick] = s->t + s->r[R_period];
    } else if (s->t >= s->r[R_next_tick] - EPS) {
        s->r[R_x] = 0.0;
        s->i[I_ticks] += 1;
        s->r[R_next_tick] += s->r[R_period];
    }
    if (s->r[R_stop_time] >= 0 && s->t >= s->r[R_stop_time] - EPS) {
        s->terminate = 1;
        snprintf(s->msg, sizeof(s->msg), "stop_time %g reached", s->r[R_stop_time]);
    }
}
