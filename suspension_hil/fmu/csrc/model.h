/* What a model gives the FMI wrappers (fmi2.c, fmi3.c): every variable (Real, Integer or
 * Boolean) is a double held in v[] at its value reference; vars.h is generated from the Python model spec
 * (suspension_hil/fmu/build.py) with N_VARS, VR_<name>, START_VALUES, MODEL_GUID. */
#ifndef HIL_MODEL_H
#define HIL_MODEL_H

#include "vars.h"

typedef struct {
    double v[N_VARS];
    double ws[64];             /* the model's own workspace (states, cached matrices) */
} ModelData;

/* after initialization: 0, or an error with *why said */
int model_init(ModelData* m, const char** why);
/* outputs from the states and the inputs now set (direct feedthrough) */
void model_outputs(ModelData* m);
/* one communication step from t of length h: 0, or an error with *why said */
int model_step(ModelData* m, double t, double h, const char** why);

#ifdef HIL_ME
/* model exchange (vars.h defines HIL_ME, N_STATES, DER_VRS): the continuous states, held by
 * the model, and their rates with the inputs now set */
double* model_states(ModelData* m);
void model_derivatives(ModelData* m, double dx[N_STATES]);
#endif

#endif
