/* FMI 1.0 co-simulation wrapper of any model in fmus/models over the generic store
 * (store.h). FMI 1.0 names every function after the model: <id>_fmiDoStep; the
 * model's identifier is MODEL_ID (vars.h). FMI 1.0 has no FMU state (no rollback)
 * and no terminate flag: a model that asks to stop makes fmiDoStep return
 * fmiDiscard, with fmiLastSuccessfulTime at its time. */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi1Functions.h"
#include "store.h"

#define F_CAT2(a, b) a##_##b
#define F_CAT(a, b) F_CAT2(a, b)
#define F(name) F_CAT(MODEL_ID, name)

typedef struct {
    Store s;
    char name[128];
    fmi1CallbackFunctions cb;
    fmi1Boolean logging;
} Inst;

static void logmsg(Inst *c, fmi1Status st, const char *fmt, ...) {
    if (!c || !c->cb.logger) return;
    if (st == fmi1OK && !c->logging) return;
    char buf[512];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof(buf), fmt, ap);
    va_end(ap);
    /* the message is the format: a logger that only reads the format (one written in
     * another language cannot read C's variadic arguments) still gets the whole text */
    char esc[1024];
    size_t j = 0;
    for (size_t k = 0; buf[k] && j + 2 < sizeof(esc); k++) {
        if (buf[k] == '%') esc[j++] = '%';
        esc[j++] = buf[k];
    }
    esc[j] = 0;
    c->cb.logger(c, c->name, st, st == fmi1OK ? "log" : "error", esc);
}

static fmi1Status fail(Inst *c, const char *fn, const char *why) {
    logmsg(c, fmi1Error, "%s: %s", fn, why);
    if (c) c->s.mode = M_ERROR;
    return fmi1Error;
}

#define INST(fn)                                                 \
    Inst *i = (Inst *)c;                                         \
    if (!i) return fmi1Error;                                    \
    if (i->s.mode == M_ERROR) return fail(i, fn, "the instance is in the error state");

const char *F(fmiGetTypesPlatform)(void) { return "standard32"; }
const char *F(fmiGetVersion)(void) { return "1.0"; }

fmi1Status F(fmiSetDebugLogging)(fmi1Component c, fmi1Boolean on) {
    if (!c) return fmi1Error;
    ((Inst *)c)->logging = on;
    return fmi1OK;
}

fmi1Component F(fmiInstantiateSlave)(fmi1String name, fmi1String guid, fmi1String location,
                                     fmi1String mime, fmi1Real timeout, fmi1Boolean visible,
                                     fmi1Boolean interactive, fmi1CallbackFunctions cb,
                                     fmi1Boolean loggingOn) {
    (void)location; (void)mime; (void)timeout; (void)visible; (void)interactive;
    if (!guid || strcmp(guid, MODEL_TOKEN) != 0 || !HAS_CS) {
        if (cb.logger)
            cb.logger(NULL, name, fmi1Error, "error",
                      "fmiInstantiateSlave: wrong GUID (" MODEL_TOKEN " expected)");
        return NULL;
    }
    Inst *c = (Inst *)calloc(1, sizeof(Inst));
    if (!c) return NULL;
    store_defaults(&c->s);
    c->s.mode = M_INSTANTIATED;
    snprintf(c->name, sizeof(c->name), "%s", name ? name : MODEL_IDENTIFIER_STR);
    c->cb = cb;
    c->logging = loggingOn;
    return c;
}

void F(fmiFreeSlaveInstance)(fmi1Component c) { free(c); }

fmi1Status F(fmiInitializeSlave)(fmi1Component c, fmi1Real tStart, fmi1Boolean stopDefined,
                                 fmi1Real tStop) {
    (void)stopDefined; (void)tStop;
    INST("fmiInitializeSlave");
    i->s.t = i->s.t_int = tStart;
    model_calc(&i->s);
#if N_Z > 0
    model_z(&i->s, i->s.z);
#endif
    i->s.mode = M_STEP;
    return fmi1OK;
}

fmi1Status F(fmiTerminateSlave)(fmi1Component c) {
    if (!c) return fmi1Error;
    ((Inst *)c)->s.mode = M_TERMINATED;
    return fmi1OK;
}

fmi1Status F(fmiResetSlave)(fmi1Component c) {
    if (!c) return fmi1Error;
    Inst *i = (Inst *)c;
    store_defaults(&i->s);
    i->s.mode = M_INSTANTIATED;
    return fmi1OK;
}

static const VarInfo *lookup(Inst *i, const char *fn, fmi1ValueReference vr, int base) {
    const VarInfo *v = find_var_of_type(vr, base);
    if (!v) fail(i, fn, "unknown value reference for this type");
    return v;
}

#define GETTER(NAME, CT, BASE, EXPR)                                                     \
    fmi1Status F(fmiGet##NAME)(fmi1Component c, const fmi1ValueReference vr[], size_t n,  \
                               CT value[]) {                                              \
        INST("fmiGet" #NAME);                                                             \
        model_calc(&i->s);                                                                \
        for (size_t k = 0; k < n; k++) {                                                  \
            const VarInfo *v = lookup(i, "fmiGet" #NAME, vr[k], BASE);                    \
            if (!v) return fmi1Error;                                                     \
            value[k] = EXPR;                                                              \
        }                                                                                 \
        return fmi1OK;                                                                    \
    }

GETTER(Real, fmi1Real, T_FLOAT64, i->s.r[v->index])
GETTER(Integer, fmi1Integer, T_INT32, (fmi1Integer)i->s.i[v->index])
GETTER(Boolean, fmi1Boolean, T_BOOLEAN, i->s.b[v->index] ? fmi1True : fmi1False)
GETTER(String, fmi1String, T_STRING, i->s.s[v->index])

/* FMI 1.0: parameters before fmiInitializeSlave, inputs at any time. */
#define SETTER(NAME, CT, BASE, STMT)                                                     \
    fmi1Status F(fmiSet##NAME)(fmi1Component c, const fmi1ValueReference vr[], size_t n,  \
                               const CT value[]) {                                        \
        INST("fmiSet" #NAME);                                                             \
        for (size_t k = 0; k < n; k++) {                                                  \
            const VarInfo *v = lookup(i, "fmiSet" #NAME, vr[k], BASE);                    \
            if (!v) return fmi1Error;                                                     \
            if (!may_set(&i->s, v)) {                                                     \
                logmsg(i, fmi1Error, "fmiSet" #NAME ": %s cannot be set now", v->name);   \
                return fmi1Error;                                                         \
            }                                                                             \
            STMT;                                                                         \
        }                                                                                 \
        return fmi1OK;                                                                    \
    }

SETTER(Real, fmi1Real, T_FLOAT64, i->s.r[v->index] = value[k])
SETTER(Integer, fmi1Integer, T_INT32, i->s.i[v->index] = value[k])
SETTER(Boolean, fmi1Boolean, T_BOOLEAN, i->s.b[v->index] = value[k] != fmi1False)
SETTER(String, fmi1String, T_STRING,
       snprintf(i->s.s[v->index], STR_MAX, "%s", value[k] ? value[k] : ""))

fmi1Status F(fmiSetRealInputDerivatives)(fmi1Component c, const fmi1ValueReference vr[],
                                         size_t n, const fmi1Integer order[],
                                         const fmi1Real value[]) {
    (void)vr; (void)order; (void)value;
    return n ? fail((Inst *)c, "fmiSetRealInputDerivatives", "not provided") : fmi1OK;
}

fmi1Status F(fmiGetRealOutputDerivatives)(fmi1Component c, const fmi1ValueReference vr[],
                                          size_t n, const fmi1Integer order[],
                                          fmi1Real value[]) {
    (void)vr; (void)order; (void)value;
    return n ? fail((Inst *)c, "fmiGetRealOutputDerivatives", "not provided") : fmi1OK;
}

fmi1Status F(fmiDoStep)(fmi1Component c, fmi1Real t, fmi1Real h, fmi1Boolean newStep) {
    (void)newStep;
    INST("fmiDoStep");
    if (i->s.mode != M_STEP) return fail(i, "fmiDoStep", "not in step mode");
    if (fabs(t - i->s.t) > 1e-9 * (1.0 + fabs(t)))
        return fail(i, "fmiDoStep", "the communication point is not the FMU's time");
    int rc = model_step(&i->s, h);
    if (rc == 1) {
        logmsg(i, fmi1Discard, "fmiDoStep: the model terminates at t = %g: %s", i->s.t,
               i->s.msg);
        return fmi1Discard;
    }
    if (rc == 3) {
        logmsg(i, fmi1Discard, "fmiDoStep: %s", i->s.msg);
        return fmi1Discard;
    }
    if (rc) return fail(i, "fmiDoStep", i->s.msg);
    return fmi1OK;
}

fmi1Status F(fmiCancelStep)(fmi1Component c) { (void)c; return fmi1Error; }

fmi1Status F(fmiGetStatus)(fmi1Component c, const fmi1StatusKind s, fmi1Status *v) {
    (void)c; (void)s; *v = fmi1OK; return fmi1OK;
}
fmi1Status F(fmiGetRealStatus)(fmi1Component c, const fmi1StatusKind s, fmi1Real *v) {
    if (!c) return fmi1Error;
    if (s == fmi1LastSuccessfulTime) { *v = ((Inst *)c)->s.t; return fmi1OK; }
    return fmi1Discard;
}
fmi1Status F(fmiGetIntegerStatus)(fmi1Component c, const fmi1StatusKind s, fmi1Integer *v) {
    (void)c; (void)s; (void)v; return fmi1Discard;
}
fmi1Status F(fmiGetBooleanStatus)(fmi1Component c, const fmi1StatusKind s, fmi1Boolean *v) {
    (void)c; (void)s; (void)v; return fmi1Discard;
}
fmi1Status F(fmiGetStringStatus)(fmi1Component c, const fmi1StatusKind s, fmi1String *v) {
    (void)c; (void)s; (void)v; return fmi1Discard;
}
