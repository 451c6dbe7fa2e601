/* FMI 3.0 co-simulation over model.h: every variable a Float64 at its value reference. What
 * the models do not use (other types, model exchange, clocks, FMU states) answers fmi3Error. */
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
    if (!token || strcmp(token, MODEL_GUID) != 0) return NULL;
    Instance* c = calloc(1, sizeof(Instance));
    if (!c) return NULL;
    c->env = env;
    c->log = logMessage;
    start(c);
    return c;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String n, fmi3String t, fmi3String r, fmi3Boolean v,
                                          fmi3Boolean l, fmi3InstanceEnvironment e,
                                          fmi3LogMessageCallback m) {
    (void)n; (void)t; (void)r; (void)v; (void)l; (void)e; (void)m;
    return NULL;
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

fmi3Status fmi3GetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t n,
                          fmi3Float64 value[], size_t nValues) {
    Instance* i = (Instance*)c;
    if (!i || nValues < n) return fmi3Error;
    if (i->initialized) model_outputs(&i->m);
    for (size_t k = 0; k < n; k++) {
        if (vr[k] >= N_VARS) { say(i, fmi3Error, "unknown value reference"); return fmi3Error; }
        value[k] = i->m.v[vr[k]];
    }
    return fmi3OK;
}

fmi3Status fmi3SetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t n,
                          const fmi3Float64 value[], size_t nValues) {
    Instance* i = (Instance*)c;
    if (!i || nValues < n) return fmi3Error;
    for (size_t k = 0; k < n; k++) {
        if (vr[k] >= N_VARS) { say(i, fmi3Error, "unknown value reference"); return fmi3Error; }
        i->m.v[vr[k]] = value[k];
    }
    return fmi3OK;
}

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
