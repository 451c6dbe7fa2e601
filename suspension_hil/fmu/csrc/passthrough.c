/* A pass-through FMU for the tests: each output takes its input's value at every step
 * (out_i = in_i after the step from t to t + h), so a value sent into it comes back out
 * one communication step later, bit for bit. */
#include "model.h"

int model_init(ModelData* m, const char** why) {
    (void)why;
    model_outputs(m);
    return 0;
}

void model_outputs(ModelData* m) { (void)m; }

int model_step(ModelData* m, double t, double h, const char** why) {
    (void)t; (void)h; (void)why;
    PASS_THROUGH(m->v);       /* vars.h: out_i = in_i for every pair */
    return 0;
}
