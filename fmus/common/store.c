/* Generic parts of the store (see store.h). */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "store.h"

extern const VarInfo VARS[];
extern const int ECHO[][2];  /* (destination, source) positions in VARS */

int kind_of(int type) {
    switch (type) {
    case T_FLOAT32: case T_FLOAT64: return K_REAL;
    case T_BOOLEAN: case T_CLOCK: return K_BOOL;
    case T_STRING: return K_STRING;
    case T_BINARY: return K_BINARY;
    default: return K_INT;
    }
}

const VarInfo *find_var(unsigned int vr) {
    for (int k = 0; k < N_VARS; k++)
        if (VARS[k].vr == vr) return &VARS[k];
    return NULL;
}

const VarInfo *find_var_of_type(unsigned int vr2, int base) {
    for (int k = 0; k < N_VARS; k++) {
        int t = VARS[k].type;
        if (VARS[k].vr2 == vr2 && (t == base || (base == T_INT32 && t == T_ENUM)))
            return &VARS[k];
    }
    return NULL;
}

int var_size(const Store *s, const VarInfo *v) {
    if (v->size_from < 0) return v->size;
    long long n = s->i[v->size_from];
    return n < 0 ? 0 : (n > v->size ? v->size : (int)n);
}

int may_set(const Store *s, const VarInfo *v) {
    switch (s->mode) {
    case M_INSTANTIATED: case M_INIT: return (v->settable & SET_INIT) != 0;
    case M_STEP: case M_EVENT: case M_CONT: case M_CLOCKS: return (v->settable & SET_RUN) != 0;
    case M_CONFIG: return (v->settable & SET_CONFIG) != 0;
    default: return 0;
    }
}

void store_echo(Store *s) {
    for (int k = 0; k < N_ECHO; k++) {
        const VarInfo *d = &VARS[ECHO[k][0]], *src = &VARS[ECHO[k][1]];
        int n = var_size(s, src);
        switch (kind_of(d->type)) {
        case K_REAL: memcpy(&s->r[d->index], &s->r[src->index], n * sizeof(double)); break;
        case K_INT: memcpy(&s->i[d->index], &s->i[src->index], n * sizeof(long long)); break;
        case K_BOOL: memcpy(&s->b[d->index], &s->b[src->index], n * sizeof(int)); break;
        case K_STRING: memcpy(s->s[d->index], s->s[src->index], STR_MAX); break;
        case K_BINARY:
            memcpy(s->bin[d->index], s->bin[src->index], BIN_MAX);
            s->binlen[d->index] = s->binlen[src->index];
            break;
        }
    }
}

void *store_save(const Store *s, void *reuse) {
    Store *copy = reuse ? (Store *)reuse : (Store *)malloc(sizeof(Store));
    if (copy) *copy = *s;
    return copy;
}

void *store_from_bytes(const void *bytes, size_t size, void *reuse) {
    if (size != sizeof(Store)) return NULL;
    Store *copy = reuse ? (Store *)reuse : (Store *)malloc(sizeof(Store));
    if (copy) memcpy(copy, bytes, size);
    return copy;
}

#if N_X > 0
extern const int X_IX[N_X], DX_IX[N_X];
#else
static const int X_IX[1] = {0}, DX_IX[1] = {0};
#endif

int store_get_x(const Store *s, double *x, size_t n) {
    if (n != N_X) return 1;
    for (size_t k = 0; k < n; k++) x[k] = s->r[X_IX[k]];
    return 0;
}

int store_set_x(Store *s, const double *x, size_t n) {
    if (n != N_X) return 1;
    for (size_t k = 0; k < n; k++) s->r[X_IX[k]] = x[k];
    return 0;
}

int store_get_dx(Store *s, double *dx, size_t n) {
    if (n != N_X) return 1;
    model_calc(s);
    for (size_t k = 0; k < n; k++) dx[k] = s->r[DX_IX[k]];
    return 0;
}

#if N_X > 0

int cs_euler(Store *s, double h, double hfix) {
    /* Whole fixed steps only: the FMU's time moves in multiples of hfix (up to a
     * rounding slack), so a communication step shorter than hfix does not advance it. */
    double t_end = s->t + h;
    while (s->t_int + hfix <= t_end + 1e-9 * hfix) {
        model_calc(s);
        for (int k = 0; k < N_X; k++) s->r[X_IX[k]] += hfix * s->r[DX_IX[k]];
        s->t_int += hfix;
        model_calc(s);
#if N_Z > 0
        double z[N_Z];
        model_z(s, z);
        int crossed = 0;
        for (int k = 0; k < N_Z; k++)
            if ((s->z[k] > 0) != (z[k] > 0)) crossed = 1;
        if (crossed) {
            model_event(s);
            model_calc(s);
            model_z(s, z);
        }
        memcpy(s->z, z, sizeof(z));
#endif
        if (!isfinite(s->r[X_IX[0]])) {
            strcpy(s->msg, "the state is not finite");
            return 2;
        }
    }
    s->t = t_end;
    return 0;
}
#else
int cs_euler(Store *s, double h, double hfix) { (void)s; (void)h; (void)hfix; return 0; }
#endif
