/* FMI 2.0 co-simulation over model.h: every variable a Real at its value reference. What the
 * models do not use (Integer, Boolean, String, FMU states, derivatives) answers fmi2Error. */
#include <stdlib.h>
#include <string.h>
#include "fmi2Functions.h"
#include "model.h"

typedef struct {
    ModelData m;
    fmi2CallbackFunctions cb;
    char name[128];
    int initialized;
} Instance;

static void say(Instance* c, fmi2Status status, const char* what) {
    if (c->cb.logger) c->cb.logger(c->cb.componentEnvironment, c->name, status, "logStatusError",
                                   "%s", what);
}

static void start(Instance* c) {
    static const double values[N_VARS] = START_VALUES;
    memcpy(c->m.v, values, sizeof values);
    memset(c->m.ws, 0, sizeof c->m.ws);
    c->initialized = 0;
}

const char* fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char* fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]) {
    (void)c; (void)on; (void)n; (void)cat;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String guid,
                              fmi2String resources, const fmi2CallbackFunctions* functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    (void)resources; (void)visible; (void)loggingOn;
    if (fmuType != fmi2CoSimulation || !guid || strcmp(guid, MODEL_GUID) != 0) return NULL;
    Instance* c = calloc(1, sizeof(Instance));
    if (!c) return NULL;
    if (functions) c->cb = *functions;
    strncpy(c->name, instanceName ? instanceName : "", sizeof c->name - 1);
    start(c);
    return c;
}

void fmi2FreeInstance(fmi2Component c) { free(c); }

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDefined, fmi2Real tol,
                               fmi2Real startTime, fmi2Boolean stopDefined, fmi2Real stop) {
    (void)tolDefined; (void)tol; (void)startTime; (void)stopDefined; (void)stop;
    return c ? fmi2OK : fmi2Error;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) { return c ? fmi2OK : fmi2Error; }

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    Instance* i = (Instance*)c;
    const char* why = "";
    if (!i) return fmi2Error;
    if (model_init(&i->m, &why)) { say(i, fmi2Error, why); return fmi2Error; }
    i->initialized = 1;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) { return c ? fmi2OK : fmi2Error; }

fmi2Status fmi2Reset(fmi2Component c) {
    if (!c) return fmi2Error;
    start((Instance*)c);
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real value[]) {
    Instance* i = (Instance*)c;
    if (!i) return fmi2Error;
    if (i->initialized) model_outputs(&i->m);
    for (size_t k = 0; k < n; k++) {
        if (vr[k] >= N_VARS) { say(i, fmi2Error, "unknown value reference"); return fmi2Error; }
        value[k] = i->m.v[vr[k]];
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                       const fmi2Real value[]) {
    Instance* i = (Instance*)c;
    if (!i) return fmi2Error;
    for (size_t k = 0; k < n; k++) {
        if (vr[k] >= N_VARS) { say(i, fmi2Error, "unknown value reference"); return fmi2Error; }
        i->m.v[vr[k]] = value[k];
    }
    return fmi2OK;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior) {
    Instance* i = (Instance*)c;
    const char* why = "";
    (void)noSetPrior;
    if (!i || !i->initialized) return fmi2Error;
    if (model_step(&i->m, t, h, &why)) { say(i, fmi2Error, why); return fmi2Error; }
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component c) { (void)c; return fmi2Error; }

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status* value) {
    (void)c; (void)s; (void)value;
    return fmi2Discard;
}
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real* value) {
    (void)c; (void)s; (void)value;
    return fmi2Discard;
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer* value) {
    (void)c; (void)s; (void)value;
    return fmi2Discard;
}
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean* value) {
    (void)c; (void)s; (void)value;
    return fmi2Discard;
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String* value) {
    (void)c; (void)s; (void)value;
    return fmi2Discard;
}
