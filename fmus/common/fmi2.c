/* FMI 2.0 wrapper (co-simulation and model exchange) of any model in
 * fmus/models over the generic store (store.h). */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "store.h"
#include "state.h"

typedef struct {
    Store s;
    char name[128];
    const fmi2CallbackFunctions *cb;
    fmi2Boolean logging;
    fmi2Type type;
} Inst;

static void logmsg(Inst *c, fmi2Status st, const char *fmt, ...) {
    if (!c || !c->cb || !c->cb->logger) return;
    if (st == fmi2OK && !c->logging) return;
    char buf[512];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof(buf), fmt, ap);
    va_end(ap);
    c->cb->logger(c->cb->componentEnvironment, c->name, st, st == fmi2OK ? "log" : "error",
                  "%s", buf);
}

static fmi2Status fail(Inst *c, const char *fn, const char *why) {
    logmsg(c, fmi2Error, "%s: %s", fn, why);
    if (c) c->s.mode = M_ERROR;
    return fmi2Error;
}

#define INST(fn)                                                 \
    Inst *i = (Inst *)c;                                         \
    if (!i) return fmi2Error;                                    \
    if (i->s.mode == M_ERROR) return fail(i, fn, "the instance is in the error state");

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n,
                               const fmi2String categories[]) {
    (void)n; (void)categories;
    if (!c) return fmi2Error;
    ((Inst *)c)->logging = on;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid,
                              fmi2String resources, const fmi2CallbackFunctions *cb,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    (void)resources; (void)visible;
    if (!guid || strcmp(guid, MODEL_TOKEN) != 0 || (type == fmi2ModelExchange && !HAS_ME)
        || (type == fmi2CoSimulation && !HAS_CS)) {
        if (cb && cb->logger)
            cb->logger(cb->componentEnvironment, name, fmi2Error, "error",
                       "fmi2Instantiate: wrong GUID (%s expected) or interface type",
                       MODEL_TOKEN);
        return NULL;
    }
    Inst *c = (Inst *)calloc(1, sizeof(Inst));
    if (!c) return NULL;
    store_defaults(&c->s);
    c->s.mode = M_INSTANTIATED;
    snprintf(c->name, sizeof(c->name), "%s", name ? name : MODEL_IDENTIFIER_STR);
    c->cb = cb;
    c->logging = loggingOn;
    c->type = type;
    return c;
}

void fmi2FreeInstance(fmi2Component c) { free(c); }

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDefined, fmi2Real tol,
                               fmi2Real start, fmi2Boolean stopDefined, fmi2Real stop) {
    (void)tolDefined; (void)tol; (void)stopDefined; (void)stop;
    INST("fmi2SetupExperiment");
    i->s.t = start;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    INST("fmi2EnterInitializationMode");
    i->s.mode = M_INIT;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    INST("fmi2ExitInitializationMode");
    i->s.t_int = i->s.t;
    model_calc(&i->s);
#if N_Z > 0
    model_z(&i->s, i->s.z);
#endif
    i->s.mode = i->type == fmi2CoSimulation ? M_STEP : M_EVENT;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) {
    if (!c) return fmi2Error;
    ((Inst *)c)->s.mode = M_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c) {
    if (!c) return fmi2Error;
    Inst *i = (Inst *)c;
    store_defaults(&i->s);
    i->s.mode = M_INSTANTIATED;
    return fmi2OK;
}

/* Get/set of one FMI 2 base type; Integer covers Enumeration. */
static const VarInfo *lookup(Inst *i, const char *fn, fmi2ValueReference vr, int base) {
    const VarInfo *v = find_var_of_type(vr, base);
    if (!v) fail(i, fn, "unknown value reference for this type");
    return v;
}

#define GETTER(NAME, CT, BASE, EXPR)                                                     \
    fmi2Status fmi2Get##NAME(fmi2Component c, const fmi2ValueReference vr[], size_t n,    \
                             CT value[]) {                                                \
        INST("fmi2Get" #NAME);                                                            \
        model_calc(&i->s);                                                                \
        for (size_t k = 0; k < n; k++) {                                                  \
            const VarInfo *v = lookup(i, "fmi2Get" #NAME, vr[k], BASE);                   \
            if (!v) return fmi2Error;                                                     \
            value[k] = EXPR;                                                              \
        }                                                                                 \
        return fmi2OK;                                                                    \
    }

GETTER(Real, fmi2Real, T_FLOAT64, i->s.r[v->index])
GETTER(Integer, fmi2Integer, T_INT32, (fmi2Integer)i->s.i[v->index])
GETTER(Boolean, fmi2Boolean, T_BOOLEAN, i->s.b[v->index] ? fmi2True : fmi2False)
GETTER(String, fmi2String, T_STRING, i->s.s[v->index])

#define SETTER(NAME, CT, BASE, STMT)                                                     \
    fmi2Status fmi2Set##NAME(fmi2Component c, const fmi2ValueReference vr[], size_t n,    \
                             const CT value[]) {                                          \
        INST("fmi2Set" #NAME);                                                            \
        for (size_t k = 0; k < n; k++) {                                                  \
            const VarInfo *v = lookup(i, "fmi2Set" #NAME, vr[k], BASE);                   \
            if (!v) return fmi2Error;                                                     \
            if (!may_set(&i->s, v)) {                                                     \
                logmsg(i, fmi2Error, "fmi2Set" #NAME ": %s cannot be set now", v->name);  \
                return fmi2Error;                                                         \
            }                                                                             \
            STMT;                                                                         \
        }                                                                                 \
        return fmi2OK;                                                                    \
    }

SETTER(Real, fmi2Real, T_FLOAT64, i->s.r[v->index] = value[k])
SETTER(Integer, fmi2Integer, T_INT32, i->s.i[v->index] = value[k])
SETTER(Boolean, fmi2Boolean, T_BOOLEAN, i->s.b[v->index] = value[k] != fmi2False)
SETTER(String, fmi2String, T_STRING,
       snprintf(i->s.s[v->index], STR_MAX, "%s", value[k] ? value[k] : ""))

/* FMU state: a heap copy of the store (state.h, shared with the other wrapper). */
FMU_STATE_FUNCTIONS(fmi2Component, fmi2FMUstate, fmi2Byte, fmi2Status, fmi2OK, fmi2Error,
                    fmi2GetFMUstate, fmi2SetFMUstate, fmi2FreeFMUstate,
                    fmi2SerializedFMUstateSize, fmi2SerializeFMUstate, fmi2DeSerializeFMUstate)

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[],
                                        size_t nu, const fmi2ValueReference z[], size_t nz,
                                        const fmi2Real dv[], fmi2Real dz[]) {
    (void)u; (void)nu; (void)z; (void)nz; (void)dv; (void)dz;
    return fail((Inst *)c, "fmi2GetDirectionalDerivative", "not provided");
}

/* ---- model exchange ---- */
fmi2Status fmi2EnterEventMode(fmi2Component c) {
    INST("fmi2EnterEventMode");
    i->s.mode = M_EVENT;
    return fmi2OK;
}

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *info) {
    INST("fmi2NewDiscreteStates");
    model_event(&i->s);
    model_calc(&i->s);
    if (i->s.terminate)
        logmsg(i, fmi2Warning, "fmi2NewDiscreteStates: the model terminates at t = %g: %s",
               i->s.t, i->s.msg);
    info->newDiscreteStatesNeeded = fmi2False;
    info->terminateSimulation = i->s.terminate ? fmi2True : fmi2False;
    info->nominalsOfContinuousStatesChanged = fmi2False;
    info->valuesOfContinuousStatesChanged = fmi2True;
    double tn = model_next_time(&i->s);
    info->nextEventTimeDefined = tn >= 0 ? fmi2True : fmi2False;
    info->nextEventTime = tn >= 0 ? tn : 0.0;
    return fmi2OK;
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) {
    INST("fmi2EnterContinuousTimeMode");
    i->s.mode = M_CONT;
    return fmi2OK;
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSetPrior,
                                       fmi2Boolean *enterEventMode, fmi2Boolean *terminate) {
    (void)noSetPrior;
    INST("fmi2CompletedIntegratorStep");
    *enterEventMode = fmi2False;
    *terminate = i->s.terminate ? fmi2True : fmi2False;
    return fmi2OK;
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real t) {
    INST("fmi2SetTime");
    i->s.t = t;
    return fmi2OK;
}

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t n) {
    INST("fmi2SetContinuousStates");
    if (store_set_x(&i->s, x, n)) return fail(i, "fmi2SetContinuousStates", "wrong number of states");
    return fmi2OK;
}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t n) {
    INST("fmi2GetContinuousStates");
    if (store_get_x(&i->s, x, n)) return fail(i, "fmi2GetContinuousStates", "wrong number of states");
    return fmi2OK;
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real dx[], size_t n) {
    INST("fmi2GetDerivatives");
    if (store_get_dx(&i->s, dx, n)) return fail(i, "fmi2GetDerivatives", "wrong number of states");
    return fmi2OK;
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real z[], size_t n) {
    INST("fmi2GetEventIndicators");
    if (n != N_Z) return fail(i, "fmi2GetEventIndicators", "wrong number of indicators");
    if (n) model_z(&i->s, z);
    return fmi2OK;
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x[], size_t n) {
    (void)c;
    for (size_t k = 0; k < n; k++) x[k] = 1.0;
    return fmi2OK;
}

/* ---- co-simulation ---- */
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                       size_t n, const fmi2Integer order[],
                                       const fmi2Real value[]) {
    (void)vr; (void)order; (void)value;
    return n ? fail((Inst *)c, "fmi2SetRealInputDerivatives", "not provided") : fmi2OK;
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                        size_t n, const fmi2Integer order[], fmi2Real value[]) {
    (void)vr; (void)order; (void)value;
    return n ? fail((Inst *)c, "fmi2GetRealOutputDerivatives", "not provided") : fmi2OK;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior) {
    (void)noSetPrior;
    INST("fmi2DoStep");
    if (i->s.mode != M_STEP) return fail(i, "fmi2DoStep", "not in step mode");
    if (fabs(t - i->s.t) > 1e-9 * (1.0 + fabs(t)))
        return fail(i, "fmi2DoStep", "the communication point is not the FMU's time");
    int rc = model_step(&i->s, h);
    if (rc == 1) {
        logmsg(i, fmi2Discard, "fmi2DoStep: the model terminates at t = %g: %s", i->s.t,
               i->s.msg);
        return fmi2Discard;
    }
    if (rc == 3) {
        logmsg(i, fmi2Discard, "fmi2DoStep: %s", i->s.msg);
        return fmi2Discard;
    }
    if (rc) return fail(i, "fmi2DoStep", i->s.msg);
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component c) { (void)c; return fmi2Error; }

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *v) {
    (void)c; (void)s; *v = fmi2OK; return fmi2OK;
}
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *v) {
    if (!c) return fmi2Error;
    if (s == fmi2LastSuccessfulTime) { *v = ((Inst *)c)->s.t; return fmi2OK; }
    return fmi2Discard;
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *v) {
    (void)c; (void)s; (void)v; return fmi2Discard;
}
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *v) {
    if (!c) return fmi2Error;
    if (s == fmi2Terminated) { *v = ((Inst *)c)->s.terminate ? fmi2True : fmi2False; return fmi2OK; }
    return fmi2Discard;
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *v) {
    (void)c; (void)s; (void)v; return fmi2Discard;
}
