/* FMI 3.0 over model.h, co-simulation or (HIL_ME) model exchange: every variable a double at
 * its value reference, got and set as Float64, Int32 or Boolean. What the models do not use
 * (other types, clocks, FMU states) answers fmi3Error (fmi3_unsupported.c). */
#include <stdlib.h>
#include <string.h>
#include "fmi3Functions.h"
#include "model.h"

typedef struct {
    ModelData m;
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback log;
    int initialized;
} Instance;

static void say(Instance* c, fmi3Status status, const char* what) {
    if (c->log) c->log(c->env, status, "logStatusError", what);
}

static void start(Instance* c) {
    static const double values[N_VARS] = START_VALUES;
    memcpy(c->m.v, values, sizeof values);
    memset(c->m.ws, 0, sizeof c->m.ws);
    c->initialized = 0;
}

static Instance* make(fmi3String token, fmi3InstanceEnvironment env, fmi3LogMessageCallback log) {
    if (!token || strcmp(token, MODEL_GUID) != 0) return NULL;
    Instance* c = calloc(1, sizeof(Instance));
    if (!c) return NULL;
    c->env = env;
    c->log = log;
    start(c);
    return c;
}

const char* fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance c, fmi3Boolean on, size_t n, const fmi3String cat[]) {
    (void)c; (void)on; (void)n; (void)cat;
    return fmi3OK;
}

fmi3Instance fmi3InstantiateCoSimulation(
    fmi3String instanceName, fmi3String token, fmi3String resources, fmi3Boolean visible,
    fmi3Boolean loggingOn, fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
    const fmi3ValueReference required[], size_t nRequired, fmi3InstanceEnvironment env,
    fmi3LogMessageCallback logMessage, fmi3IntermediateUpdateCallback intermediateUpdate) {
    (void)instanceName; (void)resources; (void)visible; (void)loggingOn; (void)eventModeUsed;
    (void)earlyReturnAllowed; (void)required; (void)nRequired; (void)intermediateUpdate;
#ifdef HIL_ME
    (void)token; (void)env; (void)logMessage;
    return NULL;
#else
    return make(token, env, logMessage);
#endif
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String n, fmi3String token, fmi3String r,
                                          fmi3Boolean v, fmi3Boolean l,
                                          fmi3InstanceEnvironment env,
                                          fmi3LogMessageCallback logMessage) {
    (void)n; (void)r; (void)v; (void)l;
#ifdef HIL_ME
    return make(token, env, logMessage);
#else
    (void)token; (void)env; (void)logMessage;
    return NULL;
#endif
}

void fmi3FreeInstance(fmi3Instance c) { free(c); }

fmi3Status fmi3EnterInitializationMode(fmi3Instance c, fmi3Boolean tolDefined, fmi3Float64 tol,
                                       fmi3Float64 startTime, fmi3Boolean stopDefined,
                                       fmi3Float64 stop) {
    (void)tolDefined; (void)tol; (void)startTime; (void)stopDefined; (void)stop;
    return c ? fmi3OK : fmi3Error;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance c) {
    Instance* i = (Instance*)c;
    const char* why = "";
    if (!i) return fmi3Error;
    if (model_init(&i->m, &why)) { say(i, fmi3Error, why); return fmi3Error; }
    i->initialized = 1;
    return fmi3OK;
}

fmi3Status fmi3EnterStepMode(fmi3Instance c) { return c ? fmi3OK : fmi3Error; }
fmi3Status fmi3Terminate(fmi3Instance c) { return c ? fmi3OK : fmi3Error; }

fmi3Status fmi3Reset(fmi3Instance c) {
    if (!c) return fmi3Error;
    start((Instance*)c);
    return fmi3OK;
}

/* the outputs (and, for model exchange, the derivatives) brought up to date for a get */
static void update(Instance* i) {
    if (!i->initialized) return;
    model_outputs(&i->m);
#ifdef HIL_ME
    static const unsigned der[N_STATES] = DER_VRS;
    double dx[N_STATES];
    model_derivatives(&i->m, dx);
    for (int k = 0; k < N_STATES; k++) i->m.v[der[k]] = dx[k];
#endif
}

/* get and set for one C type: every variable is a double in v[] */
#define ACCESSORS(Name, T, FROM)                                                              \
fmi3Status fmi3Get##Name(fmi3Instance c, const fmi3ValueReference vr[], size_t n, T value[],  \
                         size_t nValues) {                                                    \
    Instance* i = (Instance*)c;                                                               \
    if (!i || nValues < n) return fmi3Error;                                                  \
    update(i);                                                                                \
    for (size_t k = 0; k < n; k++) {                                                          \
        if (vr[k] >= N_VARS) { say(i, fmi3Error, "unknown value reference"); return fmi3Error; } \
        value[k] = (T)(i->m.v[vr[k]]);                                                        \
    }                                                                                         \
    return fmi3OK;                                                                            \
}                                                                                             \
fmi3Status fmi3Set##Name(fmi3Instance c, const fmi3ValueReference vr[], size_t n,             \
                         const T value[], size_t nValues) {                                   \
    Instance* i = (Instance*)c;                                                               \
    if (!i || nValues < n) return fmi3Error;                                                  \
    for (size_t k = 0; k < n; k++) {                                                          \
        if (vr[k] >= N_VARS) { say(i, fmi3Error, "unknown value reference"); return fmi3Error; } \
        i->m.v[vr[k]] = FROM(value[k]);                                                       \
    }                                                                                         \
    return fmi3OK;                                                                            \
}
#define AS_DOUBLE(x) ((double)(x))
#define AS_BOOL(x) ((x) ? 1.0 : 0.0)
ACCESSORS(Float64, fmi3Float64, AS_DOUBLE)
ACCESSORS(Int32, fmi3Int32, AS_DOUBLE)
ACCESSORS(Boolean, fmi3Boolean, AS_BOOL)

fmi3Status fmi3DoStep(fmi3Instance c, fmi3Float64 t, fmi3Float64 h, fmi3Boolean noSetPrior,
                      fmi3Boolean* eventHandlingNeeded, fmi3Boolean* terminateSimulation,
                      fmi3Boolean* earlyReturn, fmi3Float64* lastSuccessfulTime) {
    Instance* i = (Instance*)c;
    const char* why = "";
    (void)noSetPrior;
    if (eventHandlingNeeded) *eventHandlingNeeded = fmi3False;
    if (terminateSimulation) *terminateSimulation = fmi3False;
    if (earlyReturn) *earlyReturn = fmi3False;
    if (!i || !i->initialized) return fmi3Error;
    if (model_step(&i->m, t, h, &why)) {
        if (lastSuccessfulTime) *lastSuccessfulTime = t;
        say(i, fmi3Error, why);
        return fmi3Error;
    }
    if (lastSuccessfulTime) *lastSuccessfulTime = t + h;
    return fmi3OK;
}

#ifdef HIL_ME
/* model exchange: no events, so event mode only passes through */
fmi3Status fmi3EnterEventMode(fmi3Instance c) { return c ? fmi3OK : fmi3Error; }

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance c, fmi3Boolean* needUpdate, fmi3Boolean* terminate,
                                    fmi3Boolean* nominalsChanged, fmi3Boolean* valuesChanged,
                                    fmi3Boolean* nextTimeDefined, fmi3Float64* nextTime) {
    if (!c) return fmi3Error;
    if (needUpdate) *needUpdate = fmi3False;
    if (terminate) *terminate = fmi3False;
    if (nominalsChanged) *nominalsChanged = fmi3False;
    if (valuesChanged) *valuesChanged = fmi3False;
    if (nextTimeDefined) *nextTimeDefined = fmi3False;
    if (nextTime) *nextTime = 0.0;
    return fmi3OK;
}

fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance c) { return c ? fmi3OK : fmi3Error; }

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance c, fmi3Boolean noSetPrior,
                                       fmi3Boolean* enterEventMode, fmi3Boolean* terminate) {
    (void)noSetPrior;
    if (!c) return fmi3Error;
    if (enterEventMode) *enterEventMode = fmi3False;
    if (terminate) *terminate = fmi3False;
    return fmi3OK;
}

fmi3Status fmi3SetTime(fmi3Instance c, fmi3Float64 t) { (void)t; return c ? fmi3OK : fmi3Error; }

fmi3Status fmi3SetContinuousStates(fmi3Instance c, const fmi3Float64 x[], size_t nx) {
    Instance* i = (Instance*)c;
    if (!i || nx != N_STATES) return fmi3Error;
    memcpy(model_states(&i->m), x, sizeof(double) * N_STATES);
    return fmi3OK;
}

fmi3Status fmi3GetContinuousStates(fmi3Instance c, fmi3Float64 x[], size_t nx) {
    Instance* i = (Instance*)c;
    if (!i || nx != N_STATES) return fmi3Error;
    memcpy(x, model_states(&i->m), sizeof(double) * N_STATES);
    return fmi3OK;
}

fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance c, fmi3Float64 dx[], size_t nx) {
    Instance* i = (Instance*)c;
    if (!i || nx != N_STATES) return fmi3Error;
    model_derivatives(&i->m, dx);
    return fmi3OK;
}

fmi3Status fmi3GetEventIndicators(fmi3Instance c, fmi3Float64 z[], size_t nz) {
    (void)z;
    return c && nz == 0 ? fmi3OK : fmi3Error;
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance c, fmi3Float64 x[], size_t nx) {
    if (!c || nx != N_STATES) return fmi3Error;
    for (size_t k = 0; k < nx; k++) x[k] = 1.0;
    return fmi3OK;
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance c, size_t* n) {
    if (!c || !n) return fmi3Error;
    *n = 0;
    return fmi3OK;
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance c, size_t* n) {
    if (!c || !n) return fmi3Error;
    *n = N_STATES;
    return fmi3OK;
}
#endif
