/* FMI 2.0 over model.h, co-simulation or (HIL_ME) model exchange: every variable a double at
 * its value reference, got and set as Real, Integer or Boolean. What the models do not use
 * (String, FMU states, directional derivatives) answers fmi2Error (fmi2_unsupported.c). */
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
#ifdef HIL_ME
    if (fmuType != fmi2ModelExchange) return NULL;
#else
    if (fmuType != fmi2CoSimulation) return NULL;
#endif
    if (!guid || strcmp(guid, MODEL_GUID) != 0) return NULL;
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
fmi2Status fmi2Get##Name(fmi2Component c, const fmi2ValueReference vr[], size_t n, T value[]) { \
    Instance* i = (Instance*)c;                                                               \
    if (!i) return fmi2Error;                                                                 \
    update(i);                                                                                \
    for (size_t k = 0; k < n; k++) {                                                          \
        if (vr[k] >= N_VARS) { say(i, fmi2Error, "unknown value reference"); return fmi2Error; } \
        value[k] = (T)(i->m.v[vr[k]]);                                                        \
    }                                                                                         \
    return fmi2OK;                                                                            \
}                                                                                             \
fmi2Status fmi2Set##Name(fmi2Component c, const fmi2ValueReference vr[], size_t n,            \
                         const T value[]) {                                                   \
    Instance* i = (Instance*)c;                                                               \
    if (!i) return fmi2Error;                                                                 \
    for (size_t k = 0; k < n; k++) {                                                          \
        if (vr[k] >= N_VARS) { say(i, fmi2Error, "unknown value reference"); return fmi2Error; } \
        i->m.v[vr[k]] = FROM(value[k]);                                                       \
    }                                                                                         \
    return fmi2OK;                                                                            \
}
#define AS_DOUBLE(x) ((double)(x))
#define AS_BOOL(x) ((x) ? 1.0 : 0.0)
ACCESSORS(Real, fmi2Real, AS_DOUBLE)
ACCESSORS(Integer, fmi2Integer, AS_DOUBLE)
ACCESSORS(Boolean, fmi2Boolean, AS_BOOL)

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

#ifdef HIL_ME
/* model exchange: no events, so event mode only passes through */
fmi2Status fmi2EnterEventMode(fmi2Component c) { return c ? fmi2OK : fmi2Error; }

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo* e) {
    if (!c || !e) return fmi2Error;
    memset(e, 0, sizeof *e);
    return fmi2OK;
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) { return c ? fmi2OK : fmi2Error; }

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSetPrior,
                                       fmi2Boolean* enterEventMode, fmi2Boolean* terminate) {
    (void)noSetPrior;
    if (!c) return fmi2Error;
    if (enterEventMode) *enterEventMode = fmi2False;
    if (terminate) *terminate = fmi2False;
    return fmi2OK;
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real t) { (void)t; return c ? fmi2OK : fmi2Error; }

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx) {
    Instance* i = (Instance*)c;
    if (!i || nx != N_STATES) return fmi2Error;
    memcpy(model_states(&i->m), x, sizeof(double) * N_STATES);
    return fmi2OK;
}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    Instance* i = (Instance*)c;
    if (!i || nx != N_STATES) return fmi2Error;
    memcpy(x, model_states(&i->m), sizeof(double) * N_STATES);
    return fmi2OK;
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real dx[], size_t nx) {
    Instance* i = (Instance*)c;
    if (!i || nx != N_STATES) return fmi2Error;
    model_derivatives(&i->m, dx);
    return fmi2OK;
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real z[], size_t nz) {
    (void)z;
    return c && nz == 0 ? fmi2OK : fmi2Error;
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    if (!c || nx != N_STATES) return fmi2Error;
    for (size_t k = 0; k < nx; k++) x[k] = 1.0;
    return fmi2OK;
}
#endif
