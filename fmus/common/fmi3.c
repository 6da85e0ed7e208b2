/* FMI 3.0 wrapper (co-simulation, model exchange and scheduled execution) of any model
 * in fmus/models over the generic store (store.h): every variable type, arrays whose
 * size is a structural parameter (set in configuration mode), termination through
 * doStep's terminateSimulation; for a model that declares them, co-simulation with Event
 * Mode and early return (HAS_EVENT_MODE), Clocks and clocked variables (HAS_CLOCKS) and
 * scheduled execution (HAS_SE). */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "store.h"
#include "state.h"

typedef struct {
    Store s;
    char name[128];
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback log;
    fmi3Boolean logging;
    int cs;
    int se;                              /* instantiated for scheduled execution */
    fmi3ClockUpdateCallback clock_update; /* scheduled execution's callback */
    fmi3IntermediateUpdateCallback update; /* co-simulation's intermediate update, or NULL */
} Inst;

static void logmsg(Inst *c, fmi3Status st, const char *fmt, ...) {
    if (!c || !c->log) return;
    if (st == fmi3OK && !c->logging) return;
    char buf[512];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof(buf), fmt, ap);
    va_end(ap);
    c->log(c->env, st, st == fmi3OK ? "log" : "error", buf);
}

static fmi3Status fail(Inst *c, const char *fn, const char *why) {
    logmsg(c, fmi3Error, "%s: %s", fn, why);
    if (c) c->s.mode = M_ERROR;
    return fmi3Error;
}

static fmi3Status unsupported(fmi3Instance c, const char *fn) {
    logmsg((Inst *)c, fmi3Error, "%s is not supported by this FMU", fn);
    return fmi3Error;
}

#define INST(fn)                                                 \
    Inst *i = (Inst *)c;                                         \
    if (!i) return fmi3Error;                                    \
    if (i->s.mode == M_ERROR) return fail(i, fn, "the instance is in the error state");

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance c, fmi3Boolean on, size_t n,
                               const fmi3String categories[]) {
    (void)n; (void)categories;
    if (!c) return fmi3Error;
    ((Inst *)c)->logging = on;
    return fmi3OK;
}

static Inst *make(fmi3String name, fmi3String token, fmi3Boolean loggingOn,
                  fmi3InstanceEnvironment env, fmi3LogMessageCallback log, int cs) {
    if (!token || strcmp(token, MODEL_TOKEN) != 0 || (cs == 1 && !HAS_CS) || (!cs && !HAS_ME)
        || (cs == 2 && !HAS_SE)) {
        if (log) log(env, fmi3Error, "error",
                     "instantiation token " MODEL_TOKEN " expected, or wrong interface type");
        return NULL;
    }
    Inst *c = (Inst *)calloc(1, sizeof(Inst));
    if (!c) return NULL;
    store_defaults(&c->s);
    c->s.mode = M_INSTANTIATED;
    snprintf(c->name, sizeof(c->name), "%s", name ? name : MODEL_IDENTIFIER_STR);
    c->env = env;
    c->log = log;
    c->logging = loggingOn;
    c->cs = cs;
    return c;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String name, fmi3String token, fmi3String res,
                                          fmi3Boolean visible, fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment env,
                                          fmi3LogMessageCallback log) {
    (void)res; (void)visible;
    return make(name, token, loggingOn, env, log, 0);
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String name, fmi3String token, fmi3String res,
                                         fmi3Boolean visible, fmi3Boolean loggingOn,
                                         fmi3Boolean eventModeUsed,
                                         fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference required[], size_t nreq,
                                         fmi3InstanceEnvironment env,
                                         fmi3LogMessageCallback log,
                                         fmi3IntermediateUpdateCallback update) {
    (void)res; (void)visible; (void)required; (void)nreq;
    Inst *c = make(name, token, loggingOn, env, log, 1);
    if (c) {
        /* a model without Event Mode handles its events inside doStep whatever is asked */
        c->s.event_mode = HAS_EVENT_MODE && eventModeUsed;
        c->s.early_return = HAS_EVENT_MODE && earlyReturnAllowed;
        /* only a model that provides intermediate update ever calls it */
        c->update = HAS_INTERMEDIATE ? update : NULL;
    }
    return c;
}

#if HAS_INTERMEDIATE
int fmu_intermediate(Store *s, double *t_return) {
    Inst *c = (Inst *)s;  /* the store is the instance's first member */
    if (!c->update) return -1;
    fmi3Boolean asked = fmi3False;
    fmi3Float64 when = s->t;
    int can = s->early_return ? 1 : 0;
    /* the state at s->t is accepted: outputs may be read, no input is requested */
    c->update(c->env, s->t, fmi3False, fmi3True, fmi3True, can ? fmi3True : fmi3False,
              &asked, &when);
    if (!(can && asked)) return 0;
    *t_return = when;
    return 1;
}
#endif

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String name, fmi3String token,
                                               fmi3String res, fmi3Boolean visible,
                                               fmi3Boolean loggingOn,
                                               fmi3InstanceEnvironment env,
                                               fmi3LogMessageCallback log,
                                               fmi3ClockUpdateCallback clock,
                                               fmi3LockPreemptionCallback lock,
                                               fmi3UnlockPreemptionCallback unlock) {
    (void)res; (void)visible; (void)lock; (void)unlock;
#if HAS_SE
    Inst *c = make(name, token, loggingOn, env, log, 2);
    if (c) {
        c->cs = 0;
        c->se = 1;
        c->clock_update = clock;
    }
    return c;
#else
    (void)name; (void)token; (void)loggingOn; (void)clock;
    if (log) log(env, fmi3Error, "error", "scheduled execution is not supported by this FMU");
    return NULL;
#endif
}

void fmi3FreeInstance(fmi3Instance c) { free(c); }

fmi3Status fmi3EnterInitializationMode(fmi3Instance c, fmi3Boolean tolDefined, fmi3Float64 tol,
                                       fmi3Float64 start, fmi3Boolean stopDefined,
                                       fmi3Float64 stop) {
    (void)tolDefined; (void)tol; (void)stopDefined; (void)stop;
    INST("fmi3EnterInitializationMode");
    i->s.t = start;
    i->s.mode = M_INIT;
    return fmi3OK;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance c) {
    INST("fmi3ExitInitializationMode");
    i->s.t_int = i->s.t;
    model_calc(&i->s);
#if N_Z > 0
    model_z(&i->s, i->s.z);
#endif
    /* FMI 3.0: co-simulation with Event Mode leaves initialisation in Event Mode (the
     * importer iterates the discrete states, then enters Step Mode) */
    i->s.mode = i->se ? M_CLOCKS : (i->cs && !i->s.event_mode) ? M_STEP : M_EVENT;
    return fmi3OK;
}

fmi3Status fmi3EnterEventMode(fmi3Instance c) {
    INST("fmi3EnterEventMode");
    if (i->se) return unsupported(c, "fmi3EnterEventMode in scheduled execution");
    if (i->cs && !i->s.event_mode)
        return unsupported(c, "fmi3EnterEventMode in co-simulation without eventModeUsed");
    i->s.mode = M_EVENT;
    return fmi3OK;
}

fmi3Status fmi3Terminate(fmi3Instance c) {
    if (!c) return fmi3Error;
    ((Inst *)c)->s.mode = M_TERMINATED;
    return fmi3OK;
}

fmi3Status fmi3Reset(fmi3Instance c) {
    if (!c) return fmi3Error;
    store_defaults(&((Inst *)c)->s);
    ((Inst *)c)->s.mode = M_INSTANTIATED;
    return fmi3OK;
}

/* One getter/setter pair per numeric type; each value reference covers var_size
 * elements (arrays), in the order of the value references. */
static const VarInfo *lookup(Inst *i, const char *fn, fmi3ValueReference vr, int t1, int t2) {
    const VarInfo *v = find_var(vr);
    if (!v || (v->type != t1 && v->type != t2)) {
        char why[96];
        snprintf(why, sizeof(why), "value reference %u is not a variable of this type", vr);
        fail(i, fn, why);
        return NULL;
    }
    return v;
}

/* A clocked variable is accessed only while its Clock is active (co-simulation and model
 * exchange, after initialisation; scheduled execution accesses it around the activation
 * of its model partition). */
static int clock_allows(Inst *i, const VarInfo *x) {
    if (x->clock < 0 || i->se) return 1;
    if (i->s.mode != M_STEP && i->s.mode != M_EVENT && i->s.mode != M_CONT) return 1;
    if (i->s.b[x->clock]) return 1;
    logmsg(i, fmi3Error, "%s is a clocked variable and its Clock is not active", x->name);
    return 0;
}

#define NUMERIC(T, CT, TY1, TY2, ARR)                                                     \
    fmi3Status fmi3Get##T(fmi3Instance c, const fmi3ValueReference vr[], size_t n,        \
                          CT v[], size_t nv) {                                            \
        INST("fmi3Get" #T);                                                               \
        model_calc(&i->s);                                                                \
        size_t m = 0;                                                                     \
        for (size_t k = 0; k < n; k++) {                                                  \
            const VarInfo *x = lookup(i, "fmi3Get" #T, vr[k], TY1, TY2);                  \
            if (!x) return fmi3Error;                                                     \
            if (!clock_allows(i, x)) return fail(i, "fmi3Get" #T, x->name);              \
            int sz = var_size(&i->s, x);                                                  \
            if (m + sz > nv) return fail(i, "fmi3Get" #T, "nValues is too small");        \
            for (int e = 0; e < sz; e++) v[m++] = (CT)i->s.ARR[x->index + e];             \
        }                                                                                 \
        return fmi3OK;                                                                    \
    }                                                                                     \
    fmi3Status fmi3Set##T(fmi3Instance c, const fmi3ValueReference vr[], size_t n,        \
                          const CT v[], size_t nv) {                                      \
        INST("fmi3Set" #T);                                                               \
        size_t m = 0;                                                                     \
        for (size_t k = 0; k < n; k++) {                                                  \
            const VarInfo *x = lookup(i, "fmi3Set" #T, vr[k], TY1, TY2);                  \
            if (!x) return fmi3Error;                                                     \
            if (!may_set(&i->s, x)) {                                                     \
                logmsg(i, fmi3Error, "fmi3Set" #T ": %s cannot be set now", x->name);     \
                return fmi3Error;                                                         \
            }                                                                             \
            if (!clock_allows(i, x)) return fail(i, "fmi3Set" #T, x->name);              \
            int sz = var_size(&i->s, x);                                                  \
            if (m + sz > nv) return fail(i, "fmi3Set" #T, "nValues is too small");        \
            for (int e = 0; e < sz; e++) i->s.ARR[x->index + e] = v[m++];                 \
        }                                                                                 \
        return fmi3OK;                                                                    \
    }

NUMERIC(Float32, fmi3Float32, T_FLOAT32, T_FLOAT32, r)
NUMERIC(Float64, fmi3Float64, T_FLOAT64, T_FLOAT64, r)
NUMERIC(Int8, fmi3Int8, T_INT8, T_INT8, i)
NUMERIC(UInt8, fmi3UInt8, T_UINT8, T_UINT8, i)
NUMERIC(Int16, fmi3Int16, T_INT16, T_INT16, i)
NUMERIC(UInt16, fmi3UInt16, T_UINT16, T_UINT16, i)
NUMERIC(Int32, fmi3Int32, T_INT32, T_INT32, i)
NUMERIC(UInt32, fmi3UInt32, T_UINT32, T_UINT32, i)
NUMERIC(Int64, fmi3Int64, T_INT64, T_ENUM, i)
NUMERIC(UInt64, fmi3UInt64, T_UINT64, T_UINT64, i)
NUMERIC(Boolean, fmi3Boolean, T_BOOLEAN, T_BOOLEAN, b)

fmi3Status fmi3GetString(fmi3Instance c, const fmi3ValueReference vr[], size_t n,
                         fmi3String v[], size_t nv) {
    INST("fmi3GetString");
    model_calc(&i->s);
    if (nv < n) return fail(i, "fmi3GetString", "nValues is too small");
    for (size_t k = 0; k < n; k++) {
        const VarInfo *x = lookup(i, "fmi3GetString", vr[k], T_STRING, T_STRING);
        if (!x) return fmi3Error;
        v[k] = i->s.s[x->index];
    }
    return fmi3OK;
}

fmi3Status fmi3SetString(fmi3Instance c, const fmi3ValueReference vr[], size_t n,
                         const fmi3String v[], size_t nv) {
    INST("fmi3SetString");
    if (nv < n) return fail(i, "fmi3SetString", "nValues is too small");
    for (size_t k = 0; k < n; k++) {
        const VarInfo *x = lookup(i, "fmi3SetString", vr[k], T_STRING, T_STRING);
        if (!x) return fmi3Error;
        if (!may_set(&i->s, x)) return fail(i, "fmi3SetString", "cannot be set now");
        if (v[k] && strlen(v[k]) >= STR_MAX) return fail(i, "fmi3SetString", "string too long");
        snprintf(i->s.s[x->index], STR_MAX, "%s", v[k] ? v[k] : "");
    }
    return fmi3OK;
}

fmi3Status fmi3GetBinary(fmi3Instance c, const fmi3ValueReference vr[], size_t n,
                         size_t sizes[], fmi3Binary v[], size_t nv) {
    INST("fmi3GetBinary");
    model_calc(&i->s);
    if (nv < n) return fail(i, "fmi3GetBinary", "nValues is too small");
    for (size_t k = 0; k < n; k++) {
        const VarInfo *x = lookup(i, "fmi3GetBinary", vr[k], T_BINARY, T_BINARY);
        if (!x) return fmi3Error;
        v[k] = i->s.bin[x->index];
        sizes[k] = i->s.binlen[x->index];
    }
    return fmi3OK;
}

fmi3Status fmi3SetBinary(fmi3Instance c, const fmi3ValueReference vr[], size_t n,
                         const size_t sizes[], const fmi3Binary v[], size_t nv) {
    INST("fmi3SetBinary");
    if (nv < n) return fail(i, "fmi3SetBinary", "nValues is too small");
    for (size_t k = 0; k < n; k++) {
        const VarInfo *x = lookup(i, "fmi3SetBinary", vr[k], T_BINARY, T_BINARY);
        if (!x) return fmi3Error;
        if (!may_set(&i->s, x)) return fail(i, "fmi3SetBinary", "cannot be set now");
        if (sizes[k] > BIN_MAX) return fail(i, "fmi3SetBinary", "binary too long");
        memcpy(i->s.bin[x->index], v[k], sizes[k]);
        i->s.binlen[x->index] = sizes[k];
    }
    return fmi3OK;
}

#if HAS_CLOCKS
fmi3Status fmi3GetClock(fmi3Instance c, const fmi3ValueReference vr[], size_t n,
                        fmi3Clock v[]) {
    INST("fmi3GetClock");
    model_calc(&i->s);  /* an active model partition computes its output Clocks */
    for (size_t k = 0; k < n; k++) {
        const VarInfo *x = lookup(i, "fmi3GetClock", vr[k], T_CLOCK, T_CLOCK);
        if (!x) return fmi3Error;
        v[k] = i->s.b[x->index] ? fmi3ClockActive : fmi3ClockInactive;
        /* scheduled execution reports an output Clock's tick to the first call only */
        if (i->se && !x->settable) i->s.b[x->index] = 0;
    }
    return fmi3OK;
}
fmi3Status fmi3SetClock(fmi3Instance c, const fmi3ValueReference vr[], size_t n,
                        const fmi3Clock v[]) {
    INST("fmi3SetClock");
    if (i->s.mode != M_EVENT) return fail(i, "fmi3SetClock", "not in Event Mode");
    for (size_t k = 0; k < n; k++) {
        const VarInfo *x = lookup(i, "fmi3SetClock", vr[k], T_CLOCK, T_CLOCK);
        if (!x) return fmi3Error;
        if (!x->settable) return fail(i, "fmi3SetClock", "an output Clock cannot be set");
        i->s.b[x->index] = v[k] ? 1 : 0;
    }
    return fmi3OK;
}
#else
fmi3Status fmi3GetClock(fmi3Instance c, const fmi3ValueReference vr[], size_t n,
                        fmi3Clock v[]) {
    (void)vr; (void)v;
    return n ? unsupported(c, "fmi3GetClock") : fmi3OK;
}
fmi3Status fmi3SetClock(fmi3Instance c, const fmi3ValueReference vr[], size_t n,
                        const fmi3Clock v[]) {
    (void)vr; (void)v;
    return n ? unsupported(c, "fmi3SetClock") : fmi3OK;
}
#endif
fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance c, fmi3ValueReference vr,
                                               size_t *n) {
    (void)vr; (void)n;
    return unsupported(c, "fmi3GetNumberOfVariableDependencies");
}
fmi3Status fmi3GetVariableDependencies(fmi3Instance c, fmi3ValueReference dep, size_t ed[],
                                       fmi3ValueReference ind[], size_t ei[],
                                       fmi3DependencyKind kinds[], size_t n) {
    (void)dep; (void)ed; (void)ind; (void)ei; (void)kinds; (void)n;
    return unsupported(c, "fmi3GetVariableDependencies");
}

/* FMU state: a heap copy of the store (state.h, shared with the other wrapper). */
FMU_STATE_FUNCTIONS(fmi3Instance, fmi3FMUState, fmi3Byte, fmi3Status, fmi3OK, fmi3Error,
                    fmi3GetFMUState, fmi3SetFMUState, fmi3FreeFMUState,
                    fmi3SerializedFMUStateSize, fmi3SerializeFMUState, fmi3DeserializeFMUState)

fmi3Status fmi3GetDirectionalDerivative(fmi3Instance c, const fmi3ValueReference u[],
                                        size_t nu, const fmi3ValueReference k[], size_t nk,
                                        const fmi3Float64 seed[], size_t ns,
                                        fmi3Float64 sens[], size_t nsens) {
    (void)u; (void)nu; (void)k; (void)nk; (void)seed; (void)ns; (void)sens; (void)nsens;
    return unsupported(c, "fmi3GetDirectionalDerivative");
}
fmi3Status fmi3GetAdjointDerivative(fmi3Instance c, const fmi3ValueReference u[], size_t nu,
                                    const fmi3ValueReference k[], size_t nk,
                                    const fmi3Float64 seed[], size_t ns, fmi3Float64 sens[],
                                    size_t nsens) {
    (void)u; (void)nu; (void)k; (void)nk; (void)seed; (void)ns; (void)sens; (void)nsens;
    return unsupported(c, "fmi3GetAdjointDerivative");
}

fmi3Status fmi3EnterConfigurationMode(fmi3Instance c) {
    INST("fmi3EnterConfigurationMode");
    if (i->s.mode != M_INSTANTIATED) return fail(i, "fmi3EnterConfigurationMode", "wrong mode");
    i->s.mode = M_CONFIG;
    return fmi3OK;
}
fmi3Status fmi3ExitConfigurationMode(fmi3Instance c) {
    INST("fmi3ExitConfigurationMode");
    if (i->s.mode != M_CONFIG) return fail(i, "fmi3ExitConfigurationMode", "wrong mode");
    i->s.mode = M_INSTANTIATED;
    return fmi3OK;
}

fmi3Status fmi3GetIntervalDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t n,
                                  fmi3Float64 iv[], fmi3IntervalQualifier q[]) {
#if HAS_CLOCKS
    INST("fmi3GetIntervalDecimal");
    for (size_t k = 0; k < n; k++) {
        int qual = 0;
        if (model_clock_interval(&i->s, vr[k], &iv[k], &qual))
            return fail(i, "fmi3GetIntervalDecimal", "not a time-based Clock");
        q[k] = qual == 2 ? fmi3IntervalChanged : qual == 1 ? fmi3IntervalUnchanged
                                                           : fmi3IntervalNotYetKnown;
    }
    return fmi3OK;
#else
    (void)vr; (void)n; (void)iv; (void)q;
    return unsupported(c, "fmi3GetIntervalDecimal");
#endif
}
fmi3Status fmi3GetIntervalFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t n,
                                   fmi3UInt64 cnt[], fmi3UInt64 res[],
                                   fmi3IntervalQualifier q[]) {
    (void)vr; (void)n; (void)cnt; (void)res; (void)q;
    return unsupported(c, "fmi3GetIntervalFraction");
}
fmi3Status fmi3GetShiftDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t n,
                               fmi3Float64 s[]) {
#if HAS_CLOCKS
    INST("fmi3GetShiftDecimal");
    for (size_t k = 0; k < n; k++)
        if (model_clock_shift(&i->s, vr[k], &s[k]))
            return fail(i, "fmi3GetShiftDecimal", "not a periodic Clock");
    return fmi3OK;
#else
    (void)vr; (void)n; (void)s;
    return unsupported(c, "fmi3GetShiftDecimal");
#endif
}
fmi3Status fmi3GetShiftFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t n,
                                fmi3UInt64 cnt[], fmi3UInt64 res[]) {
    (void)vr; (void)n; (void)cnt; (void)res;
    return unsupported(c, "fmi3GetShiftFraction");
}
fmi3Status fmi3SetIntervalDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t n,
                                  const fmi3Float64 iv[]) {
    (void)vr; (void)n; (void)iv;
    return unsupported(c, "fmi3SetIntervalDecimal");
}
fmi3Status fmi3SetIntervalFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t n,
                                   const fmi3UInt64 cnt[], const fmi3UInt64 res[]) {
    (void)vr; (void)n; (void)cnt; (void)res;
    return unsupported(c, "fmi3SetIntervalFraction");
}
fmi3Status fmi3SetShiftDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t n,
                               const fmi3Float64 s[]) {
    (void)vr; (void)n; (void)s;
    return unsupported(c, "fmi3SetShiftDecimal");
}
fmi3Status fmi3SetShiftFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t n,
                                const fmi3UInt64 cnt[], const fmi3UInt64 res[]) {
    (void)vr; (void)n; (void)cnt; (void)res;
    return unsupported(c, "fmi3SetShiftFraction");
}
fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance c) { (void)c; return fmi3OK; }

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance c, fmi3Boolean *need, fmi3Boolean *term,
                                    fmi3Boolean *nom, fmi3Boolean *val, fmi3Boolean *next,
                                    fmi3Float64 *t) {
    INST("fmi3UpdateDiscreteStates");
    model_event(&i->s);
    model_calc(&i->s);
    if (i->s.terminate)
        logmsg(i, fmi3Warning, "fmi3UpdateDiscreteStates: the model terminates at t = %g: %s",
               i->s.t, i->s.msg);
    double tn = model_next_time(&i->s);
    *need = *nom = fmi3False;
    *val = fmi3True;
    *term = i->s.terminate ? fmi3True : fmi3False;
    *next = tn >= 0 ? fmi3True : fmi3False;
    *t = tn >= 0 ? tn : 0.0;
    return fmi3OK;
}

fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance c) {
    INST("fmi3EnterContinuousTimeMode");
    i->s.mode = M_CONT;
    return fmi3OK;
}
fmi3Status fmi3CompletedIntegratorStep(fmi3Instance c, fmi3Boolean no, fmi3Boolean *ev,
                                       fmi3Boolean *term) {
    (void)no;
    INST("fmi3CompletedIntegratorStep");
    *ev = fmi3False;
    *term = i->s.terminate ? fmi3True : fmi3False;
    return fmi3OK;
}
fmi3Status fmi3SetTime(fmi3Instance c, fmi3Float64 t) {
    INST("fmi3SetTime");
    i->s.t = t;
    return fmi3OK;
}

fmi3Status fmi3SetContinuousStates(fmi3Instance c, const fmi3Float64 x[], size_t n) {
    INST("fmi3SetContinuousStates");
    if (store_set_x(&i->s, x, n)) return fail(i, "fmi3SetContinuousStates", "wrong number of states");
    return fmi3OK;
}
fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance c, fmi3Float64 d[], size_t n) {
    INST("fmi3GetContinuousStateDerivatives");
    if (store_get_dx(&i->s, d, n)) return fail(i, "fmi3GetContinuousStateDerivatives", "wrong number of states");
    return fmi3OK;
}
fmi3Status fmi3GetEventIndicators(fmi3Instance c, fmi3Float64 e[], size_t n) {
    INST("fmi3GetEventIndicators");
    if (n != N_Z) return fail(i, "fmi3GetEventIndicators", "wrong number of indicators");
    if (n) model_z(&i->s, e);
    return fmi3OK;
}
fmi3Status fmi3GetContinuousStates(fmi3Instance c, fmi3Float64 x[], size_t n) {
    INST("fmi3GetContinuousStates");
    if (store_get_x(&i->s, x, n)) return fail(i, "fmi3GetContinuousStates", "wrong number of states");
    return fmi3OK;
}
fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance c, fmi3Float64 x[], size_t n) {
    (void)c;
    for (size_t k = 0; k < n; k++) x[k] = 1.0;
    return fmi3OK;
}
fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance c, size_t *n) {
    (void)c; *n = N_Z; return fmi3OK;
}
fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance c, size_t *n) {
    (void)c; *n = N_X; return fmi3OK;
}
fmi3Status fmi3EnterStepMode(fmi3Instance c) {
    INST("fmi3EnterStepMode");
    if (i->cs && i->s.mode == M_EVENT) i->s.mode = M_STEP;
    return fmi3OK;
}
fmi3Status fmi3GetOutputDerivatives(fmi3Instance c, const fmi3ValueReference vr[], size_t n,
                                    const fmi3Int32 orders[], fmi3Float64 v[], size_t nv) {
    (void)vr; (void)orders; (void)v; (void)nv;
    return n ? unsupported(c, "fmi3GetOutputDerivatives") : fmi3OK;
}

fmi3Status fmi3DoStep(fmi3Instance c, fmi3Float64 t, fmi3Float64 h, fmi3Boolean noSetPrior,
                      fmi3Boolean *eventNeeded, fmi3Boolean *terminate, fmi3Boolean *early,
                      fmi3Float64 *lastTime) {
    (void)noSetPrior;
    INST("fmi3DoStep");
    *eventNeeded = *terminate = *early = fmi3False;
    *lastTime = i->s.t;
    if (i->s.mode != M_STEP) return fail(i, "fmi3DoStep", "not in step mode");
    if (fabs(t - i->s.t) > 1e-9 * (1.0 + fabs(t)))
        return fail(i, "fmi3DoStep", "the communication point is not the FMU's time");
    int rc = model_step(&i->s, h);
    *lastTime = i->s.t;
    if (rc == 5) {  /* the importer asked for an early return (intermediate update) */
        *early = i->s.t < t + h - 1e-12 * (1.0 + fabs(t + h)) ? fmi3True : fmi3False;
        return fmi3OK;
    }
    if (rc == 4) {  /* stopped at an event: the importer enters Event Mode there */
        *eventNeeded = fmi3True;
        *early = i->s.t < t + h - 1e-12 * (1.0 + fabs(t + h)) ? fmi3True : fmi3False;
        return fmi3OK;
    }
    if (rc == 1) {
        logmsg(i, fmi3Warning, "fmi3DoStep: the model terminates at t = %g: %s", i->s.t,
               i->s.msg);
        *terminate = fmi3True;
        return fmi3OK;
    }
    if (rc == 3) {
        logmsg(i, fmi3Discard, "fmi3DoStep: %s", i->s.msg);
        return fmi3Discard;
    }
    if (rc) return fail(i, "fmi3DoStep", i->s.msg);
    return fmi3OK;
}

fmi3Status fmi3ActivateModelPartition(fmi3Instance c, fmi3ValueReference clock,
                                      fmi3Float64 t) {
#if HAS_SE
    INST("fmi3ActivateModelPartition");
    if (!i->se || i->s.mode != M_CLOCKS)
        return fail(i, "fmi3ActivateModelPartition", "not in Clock Activation Mode");
    int rc = model_activate(&i->s, clock, t);
    if (rc < 0) return fail(i, "fmi3ActivateModelPartition", "not an input Clock");
    if (rc > 0 && i->clock_update) i->clock_update(i->env);
    return fmi3OK;
#else
    (void)clock; (void)t;
    return unsupported(c, "fmi3ActivateModelPartition");
#endif
}
