/* A clock that asks to stop: x = time, steps counts the doSteps. At stop_time
 * (>= 0) the step ends early and the FMU asks the master to terminate (FMI 2:
 * fmi2Discard with fmi2Terminated true; FMI 3: terminateSimulation); at
 * fail_time (>= 0) doStep returns an error status, at discard_time (>= 0)
 * Discard without asking to stop. */
#include <stdio.h>

#include "store.h"

void model_calc(Store *s) { s->r[R_x] = s->t; }
void model_z(Store *s, double *z) { (void)s; (void)z; }
double model_next_time(const Store *s) { (void)s; return -1.0; }
void model_event(Store *s) { (void)s; }

int model_step(Store *s, double h) {
    double t_end = s->t + h, stop = s->r[R_stop_time], fail = s->r[R_fail_time];
    double discard = s->r[R_discard_time];
    if (discard >= 0 && t_end > discard + 1e-12) {
        snprintf(s->msg, sizeof(s->msg), "step past discard_time %g refused", discard);
        return 3;
    }
    if (fail >= 0 && t_end > fail + 1e-12) {
        snprintf(s->msg, sizeof(s->msg), "deliberate error at t = %g (fail_time)", fail);
        return 2;
    }
    if (stop >= 0 && t_end > stop + 1e-12) {
        s->t = stop > s->t ? stop : s->t;
        s->terminate = 1;
        s->i[I_steps] += 1;
        snprintf(s->msg, sizeof(s->msg), "stop_time %g reached", stop);
        return 1;
    }
    s->t = t_end;
    s->i[I_steps] += 1;
    return 0;
}
