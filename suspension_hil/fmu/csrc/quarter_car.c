/* The quarter car of suspension-hil as an FMU: x' = A x + B u + B1 w + G g, y = C x + D u (the
 * paper's eq (1)-(5)), stepped by the exact zero-order hold of [A | B B1 G] over the step,
 * with the same floating-point order as plant_rt/quarter_car.py, so the two agree to rounding.
 * g is the unilateral tyre's correction (tyre_unilateral): once the tyre's load F_static + dF
 * is gone, -(F_static + dF) upward on the wheel, held over the step (vehicle.model).
 * States: x1 = zs - zu, x2 = zs', x3 = zu - zr, x4 = zu'. Inputs: force (N), road_velocity
 * (m/s, the road's mean rise over the step). Outputs: body_acc, susp_travel, tyre_defl, x1-x4.
 */
#include <math.h>
#include <string.h>
#include "model.h"

#define X 0          /* ws[0..3]: the states */
#define AD 8         /* ws[8..23] Ad, ws[24..27] Bd, ws[28..31] Ed, ws[32..35] Gd */
#define BD 24
#define ED 28
#define GD 32
#define H 36         /* ws[36] the step the matrices are for; ws[37..42] the parameters */
#define PAR 37
#define N 7          /* the augmented system: 4 states, force, road velocity, wheel force */
#define GRAVITY 9.81

static void params(const ModelData* m, double p[6]) {
    p[0] = m->v[VR_ms_kg]; p[1] = m->v[VR_mu_kg]; p[2] = m->v[VR_ks_n_per_m];
    p[3] = m->v[VR_kt_n_per_m]; p[4] = m->v[VR_cs_n_s_per_m]; p[5] = m->v[VR_ct_n_s_per_m];
}

/* the upward force on the wheel that cancels the linear tyre's pull once its load is gone */
static double contact(const ModelData* m, const double p[6], const double* x, double w) {
    double fs = (p[0] + p[1]) * GRAVITY;
    double r = -((p[3] / fs) * x[2] + (p[5] / fs) * (x[3] - w));
    return m->v[VR_tyre_unilateral] != 0.0 && r < -1.0 ? fs * (-1.0 - r) : 0.0;
}

static void continuous(const double p[6], double A[16], double B[4], double B1[4]) {
    double ms = p[0], mu = p[1], ks = p[2], kt = p[3], cs = p[4], ct = p[5];
    double a[16] = {0.0, 1.0, 0.0, -1.0,
                    -ks / ms, -cs / ms, 0.0, cs / ms,
                    0.0, 0.0, 0.0, 1.0,
                    ks / mu, cs / mu, -kt / mu, -(cs + ct) / mu};
    double b[4] = {0.0, 1.0 / ms, 0.0, -1.0 / mu};
    double b1[4] = {0.0, 0.0, -1.0, ct / mu};
    memcpy(A, a, sizeof a); memcpy(B, b, sizeof b); memcpy(B1, b1, sizeof b1);
}

static void matmul(const double A[N * N], const double B[N * N], double C[N * N]) {
    for (int i = 0; i < N; i++)
        for (int j = 0; j < N; j++) {
            double s = 0.0;
            for (int k = 0; k < N; k++) s += A[N * i + k] * B[N * k + j];
            C[N * i + j] = s;
        }
}

/* exp(M): scaling to a norm of at most 1/2, Taylor to convergence, squaring back */
static void expm(const double M[N * N], double E[N * N]) {
    double norm = 0.0, A[N * N], term[N * N], next[N * N];
    for (int i = 0; i < N; i++) {
        double row = 0.0;
        for (int j = 0; j < N; j++) row += fabs(M[N * i + j]);
        if (row > norm) norm = row;
    }
    int s = 0;
    while (norm > 0.5) { norm *= 0.5; s++; }
    double scale = ldexp(1.0, -s);
    for (int i = 0; i < N * N; i++) { A[i] = M[i] * scale; term[i] = E[i] = (i % (N + 1) == 0); }
    for (int k = 1; k <= 40; k++) {
        matmul(term, A, next);
        double big = 0.0;
        for (int i = 0; i < N * N; i++) {
            term[i] = next[i] / k;
            E[i] += term[i];
            if (fabs(term[i]) > big) big = fabs(term[i]);
        }
        if (big < 1e-300 || big < 1e-18 * 1e-3) break;
    }
    for (int i = 0; i < s; i++) {
        matmul(E, E, next);
        memcpy(E, next, sizeof next);
    }
}

static void discretise(ModelData* m, double h) {
    double p[6], A[16], B[4], B1[4], M[N * N] = {0}, E[N * N];
    params(m, p);
    continuous(p, A, B, B1);
    for (int i = 0; i < 4; i++) {
        for (int j = 0; j < 4; j++) M[N * i + j] = A[4 * i + j] * h;
        M[N * i + 4] = B[i] * h;
        M[N * i + 5] = B1[i] * h;
    }
    M[N * 3 + 6] = (1.0 / p[1]) * h;          /* G = [0 0 0 1/mu]: a force on the wheel */
    expm(M, E);
    for (int i = 0; i < 4; i++) {
        for (int j = 0; j < 4; j++) m->ws[AD + 4 * i + j] = E[N * i + j];
        m->ws[BD + i] = E[N * i + 4];
        m->ws[ED + i] = E[N * i + 5];
        m->ws[GD + i] = E[N * i + 6];
    }
    m->ws[H] = h;
    memcpy(&m->ws[PAR], p, sizeof p);
}

static int check_params(const ModelData* m, const char** why) {
    double p[6];
    params(m, p);
    for (int i = 0; i < 4; i++)
        if (!(p[i] > 0.0) || !isfinite(p[i])) { *why = "masses and stiffnesses must be > 0"; return 1; }
    for (int i = 4; i < 6; i++)
        if (!(p[i] >= 0.0) || !isfinite(p[i])) { *why = "dampers must be >= 0"; return 1; }
    return 0;
}

int model_init(ModelData* m, const char** why) {
    if (check_params(m, why)) return 1;
    for (int i = 0; i < 4; i++) m->ws[X + i] = 0.0;
    m->ws[H] = -1.0;
    model_outputs(m);
    return 0;
}

void model_outputs(ModelData* m) {
    double p[6], A[16], B[4], B1[4];
    params(m, p);
    continuous(p, A, B, B1);
    const double* x = &m->ws[X];
    double u = m->v[VR_force];
    /* C = [A row 2; 1 0 0 0; 0 0 1 0], D = [1/ms, 0, 0], in the native order */
    m->v[VR_body_acc] = A[4] * x[0] + A[5] * x[1] + A[6] * x[2] + A[7] * x[3] + (1.0 / p[0]) * u;
    m->v[VR_susp_travel] = 1.0 * x[0] + 0.0 * x[1] + 0.0 * x[2] + 0.0 * x[3] + 0.0 * u;
    m->v[VR_tyre_defl] = 0.0 * x[0] + 0.0 * x[1] + 1.0 * x[2] + 0.0 * x[3] + 0.0 * u;
    m->v[VR_x1] = x[0]; m->v[VR_x2] = x[1]; m->v[VR_x3] = x[2]; m->v[VR_x4] = x[3];
}

int model_step(ModelData* m, double t, double h, const char** why) {
#ifdef VR_fail_at_s
    if (m->v[VR_fail_at_s] >= 0.0 && t >= m->v[VR_fail_at_s] - 1e-12) {
        *why = "fail_at_s reached (a test's failing step)";
        return 1;
    }
#else
    (void)t;
#endif
    if (!(h > 0.0)) { *why = "the step size must be > 0"; return 1; }
    double p[6];
    params(m, p);
    if (h != m->ws[H] || memcmp(p, &m->ws[PAR], sizeof p) != 0) {
        if (check_params(m, why)) return 1;
        discretise(m, h);
    }
    double* x = &m->ws[X];
    double u = m->v[VR_force], w = m->v[VR_road_velocity], nx[4];
    double g = contact(m, p, x, w);
    for (int i = 0; i < 4; i++) {
        const double* a = &m->ws[AD + 4 * i];
        nx[i] = a[0] * x[0] + a[1] * x[1] + a[2] * x[2] + a[3] * x[3] + m->ws[BD + i] * u
                + m->ws[ED + i] * w + m->ws[GD + i] * g;
    }
    memcpy(x, nx, sizeof nx);
    model_outputs(m);
    return 0;
}

#ifdef HIL_ME
double* model_states(ModelData* m) { return &m->ws[X]; }

void model_derivatives(ModelData* m, double dx[N_STATES]) {
    double p[6], A[16], B[4], B1[4];
    params(m, p);
    continuous(p, A, B, B1);
    const double* x = &m->ws[X];
    double u = m->v[VR_force], w = m->v[VR_road_velocity];
    double g = contact(m, p, x, w);
    for (int i = 0; i < 4; i++)
        dx[i] = A[4 * i] * x[0] + A[4 * i + 1] * x[1] + A[4 * i + 2] * x[2] + A[4 * i + 3] * x[3]
                + B[i] * u + B1[i] * w + (i == 3 ? g / p[1] : 0.0);
}
#endif
