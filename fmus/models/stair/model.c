/* A staircase of time events: y rises by `height` at offset + k period (k >= 1). The
 * next step is fmi3UpdateDiscreteStates' nextEventTime. With eventModeUsed, doStep stops
 * at a step (early when it lies inside the step and earlyReturnAllowed) with
 * eventHandlingNeeded, and fmi3UpdateDiscreteStates takes it; otherwise doStep takes it
 * itself and goes on. */
#include <math.h>

#include "store.h"

void model_calc(Store *s) { (void)s; }
void model_z(Store *s, double *z) { (void)s; (void)z; }

double model_next_time(const Store *s) {
    return s->r[R_offset] + (double)(s->i[I_steps] + 1) * s->r[R_period];
}

static double slack(double t) { return 1e-12 * fmax(1.0, fabs(t)); }

void model_event(Store *s) {
    while (s->t >= model_next_time(s) - slack(s->t)) {
        s->i[I_steps] += 1;
        s->r[R_y] = (double)s->i[I_steps] * s->r[R_height];
    }
}

int model_step(Store *s, double h) {
    double t_end = s->t + h;
    for (;;) {
        double tn = model_next_time(s);
        if (tn > t_end + slack(t_end)) break;
        if (s->event_mode && (tn >= t_end - slack(t_end) || s->early_return)) {
            s->t = tn >= t_end - slack(t_end) ? t_end : tn;
            return 4;
        }
        s->t = tn;
        model_event(s);
    }
    s->t = t_end;
    return 0;
}
