/* The quadrotor plant (components/quadrotor/native/model.c) on the generic wrappers: the
 * store holds the state, inputs and parameters in ModelState's order, so a
 * step copies them into a ModelState and back. */
#include <string.h>

#include "model.h"
#include "store.h"

static void to_model(const Store *s, ModelState *m) {
    memcpy(m->x, &s->r[R_x], sizeof(m->x));
    memcpy(m->u, &s->r[R_T1], sizeof(m->u));
    memcpy(m->p, &s->r[R_m], (P_X0 + NX) * sizeof(double));
    m->t = s->t;
}

void model_calc(Store *s) {
    /* Until initialisation ends the state follows its initial-value parameters. */
    if (s->mode == M_INSTANTIATED || s->mode == M_INIT)
        memcpy(&s->r[R_x], &s->r[R_x0], NX * sizeof(double));
}

int model_step(Store *s, double h) {
    ModelState m;
    to_model(s, &m);
    int rc = model_do_step(&m, h, s->msg, sizeof(s->msg));
    if (rc) return 2;
    memcpy(&s->r[R_x], m.x, sizeof(m.x));
    s->t = m.t;
    return 0;
}

double model_next_time(const Store *s) { (void)s; return -1.0; }
void model_z(Store *s, double *z) { (void)s; (void)z; }
void model_event(Store *s) { (void)s; }
