/* Clocks for FMI 3.0 co-simulation (in Event Mode) and scheduled execution. The model
 * partitions run once per instant in which their input Clock is active:
 *   periodic  (constant, every 0.25 s from 0.1 s): counts n_periodic; at every
 *             out_every-th tick the output Clock out ticks with y = n_periodic;
 *   countdown (its k-th interval is countdown_step * k): counts n_countdown, keeps the
 *             time in t_countdown and announces its next interval;
 *   trigger   (triggered by the importer): counts n_trigger, copies the clocked input u
 *             to last_u.
 * `last` is the value reference of the Clock whose partition ran last. */
#include <math.h>

#include "store.h"

#define DONE_PERIODIC 1
#define DONE_COUNTDOWN 2
#define DONE_TRIGGER 4

static void partitions(Store *s) {
    long long done = s->i[I_done];
    if (s->b[C_periodic] && !(done & DONE_PERIODIC)) {
        done |= DONE_PERIODIC;
        s->i[I_last] = VR_periodic;
        s->i[I_n_periodic] += 1;
        if (s->i[I_out_every] > 0 && s->i[I_n_periodic] % s->i[I_out_every] == 0) {
            s->b[C_out] = 1;
            s->i[I_n_out] += 1;
            s->r[R_y] = (double)s->i[I_n_periodic];
        }
    }
    if (s->b[C_countdown] && !(done & DONE_COUNTDOWN)) {
        done |= DONE_COUNTDOWN;
        s->i[I_last] = VR_countdown;
        s->i[I_n_countdown] += 1;
        s->r[R_t_countdown] = s->t;
        s->b[B_cd_changed] = 1;
    }
    if (s->b[C_trigger] && !(done & DONE_TRIGGER)) {
        done |= DONE_TRIGGER;
        s->i[I_last] = VR_trigger;
        s->i[I_n_trigger] += 1;
        s->r[R_last_u] = s->r[R_u];
    }
    s->i[I_done] = done;
}

static void deactivate(Store *s) {
    s->b[C_periodic] = s->b[C_countdown] = s->b[C_trigger] = s->b[C_out] = 0;
    s->i[I_done] = 0;
}

void model_calc(Store *s) {
    if (s->mode == M_EVENT) partitions(s);
}
void model_z(Store *s, double *z) { (void)s; (void)z; }
double model_next_time(const Store *s) { (void)s; return -1.0; }

/* fmi3UpdateDiscreteStates: the partitions not yet run, then the Clocks go inactive */
void model_event(Store *s) {
    partitions(s);
    deactivate(s);
}

int model_step(Store *s, double h) {
    s->t += h;
    return 0;
}

int model_clock_interval(Store *s, unsigned int vr, double *interval, int *qualifier) {
    if (vr == VR_periodic) {
        *interval = 0.25;
        *qualifier = 1;
        return 0;
    }
    if (vr == VR_countdown) {
        *interval = s->r[R_countdown_step] * (double)(s->i[I_n_countdown] + 1);
        /* the first interval is new in initialisation, each next one after its tick */
        *qualifier = s->mode == M_INIT || s->b[B_cd_changed] ? 2 : 1;
        s->b[B_cd_changed] = 0;
        return 0;
    }
    return 1;
}

int model_clock_shift(Store *s, unsigned int vr, double *shift) {
    (void)s;
    if (vr != VR_periodic) return 1;
    *shift = 0.1;
    return 0;
}

int model_activate(Store *s, unsigned int vr, double t) {
    if (vr != VR_periodic && vr != VR_countdown && vr != VR_trigger) return -1;
    s->t = t;
    s->b[vr == VR_periodic ? C_periodic : vr == VR_countdown ? C_countdown : C_trigger] = 1;
    partitions(s);
    int update = s->b[C_out] || s->b[B_cd_changed];
    s->b[C_periodic] = s->b[C_countdown] = s->b[C_trigger] = 0;  /* out: until read */
    s->i[I_done] = 0;
    return update;
}
