/* BoltPolicy: FMI 2.0 co-simulation FMU of a trained shaft policy (bolttwin export --fmu).
 *
 * The whole chain from the measured pose to the shaft setpoint, as the station's Python
 * runs it for a `shaft` run without the pose estimate (twin.observation, twin.actions,
 * twin.env.BoltPostureEnv.step), in plain C with the weights of policy_model.h:
 *
 *   obs  = clip([frames / (max tilt, max tilt, clearance, clearance), moves / max_move,
 *                context.encode()], +-OBS_BOUND)             (double, then float32)
 *   x    = clip((obs - mean) / std, +-OBS_CLIP)             (float32, the running norm)
 *   a    = clip(MLP(x), low, high)                          (3 linear layers)
 *   move = a * max_move_mm;  set = set + move, scaled back onto the travel circle
 *
 * The policy acts at t = start + k * sample_period_s (one env step), holding the setpoint
 * in between; frames and its own applied moves are kept newest first (HISTORY of each,
 * missing ones zero), exactly as the env's deques. No global state, no allocation after
 * instantiation, no dependency beyond libm.
 *
 * The FMI 2.0 functions, their mode checks and the FMU state (a struct copy) are the shared
 * skeleton's (fmi2_skeleton.c); this file is the model.
 */
#include <math.h>
#include <string.h>

#include "fmi2_skeleton.h"
#include "policy_model.h"

#define N_CONTEXT 13

enum {
    VR_CLEARANCE = 0, VR_MAX_TILT = 1, VR_LEVER = 2, VR_TOP_LEVER = 3, VR_SPRINGBACK = 4,
    VR_TILT_TOL = 5, VR_OFFSET_TOL = 6, VR_MAX_MOVE = 7, VR_MAX_TILT_STEP = 8, VR_NOISE_MM = 9,
    VR_NOISE_DEG = 10, VR_WALL_FRICTION = 11, VR_SATURATION = 12,
    VR_TRAVEL = 13, VR_PERIOD = 14,
    VR_IN = 15,  /* theta_xz_deg, theta_yz_deg, s_x_mm, s_y_mm */
    VR_SET = 19, /* x_set_mm, y_set_mm */
    VR_MOVE = 21, /* move_x_mm, move_y_mm */
    N_REALS = 23
};

static const char *const NAMES[N_REALS] = {
    "clearance_mm", "max_tilt_deg", "lever_mm", "top_lever_mm", "springback_deg",
    "tilt_tol_deg", "offset_tol_mm", "max_move_mm", "max_tilt_step_deg", "noise_mm",
    "noise_deg", "wall_friction", "servo_saturation_mm", "shaft_travel_max_mm",
    "sample_period_s", "theta_xz_deg", "theta_yz_deg", "s_x_mm", "s_y_mm", "x_set_mm",
    "y_set_mm", "move_x_mm", "move_y_mm"};

static const Fmi2Causality CAUSALITY[N_REALS] = {
    FMI2_PARAMETER, FMI2_PARAMETER, FMI2_PARAMETER, FMI2_PARAMETER, FMI2_PARAMETER,
    FMI2_PARAMETER, FMI2_PARAMETER, FMI2_PARAMETER, FMI2_PARAMETER, FMI2_PARAMETER,
    FMI2_PARAMETER, FMI2_PARAMETER, FMI2_PARAMETER, FMI2_PARAMETER, FMI2_PARAMETER,
    FMI2_INPUT, FMI2_INPUT, FMI2_INPUT, FMI2_INPUT,
    FMI2_OUTPUT, FMI2_OUTPUT, FMI2_OUTPUT, FMI2_OUTPUT};

/* The model's state as plain data (the skeleton adds mode and time to an FMU state). */
typedef struct {
    double r[N_REALS];
    double frames[HISTORY][4]; /* newest first */
    double moves[HISTORY][2];
    int n_frames, n_moves;
    long samples; /* decisions taken since initialisation */
    double start; /* the start time: decisions at start + k * sample_period_s */
} State;

static void reset(void *state) {
    State *s = state;
    memset(s, 0, sizeof *s);
    memcpy(s->r, START_VALUES, sizeof START_VALUES);
}

/* ---------------------------------------------------------------- the policy */

static double clip(double v, double lo, double hi) { return v < lo ? lo : (v > hi ? hi : v); }

/* The observation vector as twin.observation.ObservationLayout(HISTORY, False).encode. */
static void observe(const State *s, float obs[OBS_DIM]) {
    const double *r = s->r;
    const double c = r[VR_CLEARANCE], t = r[VR_MAX_TILT], m = r[VR_MAX_MOVE];
    const double scales[4] = {t, t, c, c};
    const double ctx[N_CONTEXT] = {
        c, t, r[VR_LEVER], r[VR_TOP_LEVER], r[VR_SPRINGBACK] / t, r[VR_TILT_TOL] / t,
        r[VR_OFFSET_TOL] / c, m / c, r[VR_MAX_TILT_STEP] / t, r[VR_NOISE_MM] / c,
        r[VR_NOISE_DEG] / t, r[VR_WALL_FRICTION], r[VR_SATURATION] / c};
    double v[OBS_DIM];
    int k, i;
    memset(v, 0, sizeof v);
    for (k = 0; k < s->n_frames; k++)
        for (i = 0; i < 4; i++) v[4 * k + i] = s->frames[k][i] / scales[i];
    for (k = 0; k < s->n_moves; k++)
        for (i = 0; i < 2; i++) v[4 * HISTORY + 2 * k + i] = s->moves[k][i] / m;
    for (i = 0; i < N_CONTEXT; i++) v[6 * HISTORY + i] = ctx[i];
    for (i = 0; i < OBS_DIM; i++) obs[i] = (float)clip(v[i], -OBS_BOUND, OBS_BOUND);
}

static float activate(double v) { return ACT_TANH ? (float)tanh((float)v) : (v > 0 ? (float)v : 0.0f); }

/* y = act(W x + b) with float weights, accumulated in double and rounded once. */
static void layer(int n_out, int n_in, const float *w, const float *b, const float *x, float *y,
                  int last) {
    int o, i;
    for (o = 0; o < n_out; o++) {
        double acc = 0.0;
        for (i = 0; i < n_in; i++) acc += (double)w[o * n_in + i] * (double)x[i];
        acc = (double)((float)acc + b[o]);
        y[o] = last ? (float)acc : activate(acc);
    }
}

/* The deterministic action in [low, high] for the observation (the actor's mean). */
static void act(const float obs[OBS_DIM], float action[ACT_DIM]) {
    float x[OBS_DIM], h1[HIDDEN], h2[HIDDEN], out[ACT_DIM];
    int i;
    for (i = 0; i < OBS_DIM; i++) {
        float z = NORMALISE ? (obs[i] - OBS_MEAN[i]) / OBS_STD[i] : obs[i];
        x[i] = NORMALISE ? (z < -OBS_CLIP ? -OBS_CLIP : (z > OBS_CLIP ? OBS_CLIP : z)) : z;
    }
    layer(HIDDEN, OBS_DIM, &W0[0][0], B0, x, h1, 0);
    layer(HIDDEN, HIDDEN, &W1[0][0], B1, h1, h2, 0);
    layer(ACT_DIM, HIDDEN, &W2[0][0], B2, h2, out, 1);
    for (i = 0; i < ACT_DIM; i++)
        action[i] = out[i] < ACT_LOW[i] ? ACT_LOW[i] : (out[i] > ACT_HIGH[i] ? ACT_HIGH[i] : out[i]);
}

/* One decision: the newest frame in, the setpoint and the applied move out. */
static void decide(State *s) {
    float obs[OBS_DIM], a[ACT_DIM];
    double set[2], radius;
    int i;
    memmove(s->frames[1], s->frames[0], sizeof(double) * 4 * (HISTORY - 1));
    for (i = 0; i < 4; i++) s->frames[0][i] = s->r[VR_IN + i];
    if (s->n_frames < HISTORY) s->n_frames++;
    observe(s, obs);
    act(obs, a);
    for (i = 0; i < 2; i++) set[i] = s->r[VR_SET + i] + clip((double)a[i], -1.0, 1.0) * s->r[VR_MAX_MOVE];
    radius = hypot(set[0], set[1]);
    if (radius > s->r[VR_TRAVEL]) {
        double f = s->r[VR_TRAVEL] / radius;
        set[0] *= f;
        set[1] *= f;
    }
    memmove(s->moves[1], s->moves[0], sizeof(double) * 2 * (HISTORY - 1));
    for (i = 0; i < 2; i++) {
        s->r[VR_MOVE + i] = s->moves[0][i] = set[i] - s->r[VR_SET + i];
        s->r[VR_SET + i] = set[i];
    }
    if (s->n_moves < HISTORY) s->n_moves++;
    s->samples++;
}

/* ---------------------------------------------------------------- FMI 2.0 hooks */

static fmi2Status exit_initialization(Fmi2Instance *fmu) {
    State *s = fmu->state;
    int vr;
    for (vr = VR_CLEARANCE; vr <= VR_PERIOD; vr++) {
        int positive = vr == VR_CLEARANCE || vr == VR_MAX_TILT || vr == VR_MAX_MOVE ||
                       vr == VR_TRAVEL;
        if (!isfinite(s->r[vr]) || (positive && !(s->r[vr] > 0.0)) || s->r[vr] < 0.0) {
            fmi2_log(fmu, fmi2Error, "fmi2ExitInitializationMode: %s = %g: expected a finite "
                     "number %s", NAMES[vr], s->r[vr], positive ? "> 0" : ">= 0");
            return fmi2Error;
        }
    }
    s->start = fmu->life.time; /* fmi2SetupExperiment's start time (0 without it) */
    return fmi2OK;
}

static fmi2Real get_real(const Fmi2Instance *fmu, fmi2ValueReference vr) {
    return ((const State *)fmu->state)->r[vr];
}

static void set_real(Fmi2Instance *fmu, fmi2ValueReference vr, fmi2Real value) {
    ((State *)fmu->state)->r[vr] = value;
}

static fmi2Status do_step(Fmi2Instance *fmu, fmi2Real t, fmi2Real h) {
    State *s = fmu->state;
    const double period = s->r[VR_PERIOD];
    const double next = s->start + (double)s->samples * period;
    int i;
    (void)h;
    for (i = 0; i < 4; i++) {
        if (!isfinite(s->r[VR_IN + i])) {
            fmi2_log(fmu, fmi2Error, "fmi2DoStep: %s = %g at t = %g is not finite",
                     NAMES[VR_IN + i], s->r[VR_IN + i], t);
            return fmi2Error;
        }
    }
    /* a decision at each sample instant; the slack absorbs an accumulated time */
    if (period <= 0.0 || t >= next - 1e-6 * period) decide(s);
    else for (i = 0; i < 2; i++) s->r[VR_MOVE + i] = 0.0;
    return fmi2OK;
}

static const char *const LOG_CATEGORIES[] = {"logEvents", "logStatusError", NULL};

const Fmi2Model fmi2_model = {
    .identifier = "BoltPolicy",
    .guid = POLICY_GUID,
    .log_categories = LOG_CATEGORIES,
    .n_reals = N_REALS,
    .real_names = NAMES,
    .real_causality = CAUSALITY,
    .n_integers = 0,
    .state_size = sizeof(State),
    .state_tag = NULL, /* canSerializeFMUstate="false" */
    .reset = reset,
    .exit_initialization = exit_initialization,
    .do_step = do_step,
    .get_real = get_real,
    .set_real = set_real,
};
