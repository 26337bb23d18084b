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
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <string.h>

#include "fmi2Functions.h"
#include "policy_model.h"

#define CAT_EVENTS "logEvents"
#define CAT_ERROR "logStatusError"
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

typedef enum { MODE_INSTANTIATED, MODE_INIT, MODE_STEP, MODE_TERMINATED } Mode;

/* The complete state as plain data: an FMU state is a struct copy. */
typedef struct {
    double r[N_REALS];
    double frames[HISTORY][4]; /* newest first */
    double moves[HISTORY][2];
    int n_frames, n_moves;
    long samples; /* decisions taken since initialisation */
    double start, time;
    int mode;
} State;

typedef struct {
    State s;
    fmi2CallbackFunctions cb;
    char name[128];
    int log_events;
} Policy;

static void log_msg(const Policy *c, fmi2Status status, const char *fmt, ...) {
    char buf[512];
    va_list ap;
    if (status == fmi2OK && !c->log_events) return;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    for (char *p = buf; *p; p++)
        if (*p == '%') *p = ' '; /* loggers may expand printf directives */
    c->cb.logger(c->cb.componentEnvironment, c->name, status,
                 status == fmi2OK ? CAT_EVENTS : CAT_ERROR, "%s", buf);
}

static void reset_state(State *s) {
    memset(s, 0, sizeof *s);
    memcpy(s->r, START_VALUES, sizeof START_VALUES);
    s->mode = MODE_INSTANTIATED;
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

/* ---------------------------------------------------------------- FMI 2.0 */

#define GUARD(comp, fname, ok_modes)                                                   \
    Policy *c = (Policy *)(comp);                                                      \
    if (c == NULL) return fmi2Error;                                                   \
    if (!((ok_modes) & (1u << c->s.mode))) {                                           \
        log_msg(c, fmi2Error, "%s: not allowed in mode %d", fname, c->s.mode);         \
        return fmi2Error;                                                              \
    }
#define ANY 15u
#define M(x) (1u << (x))

FMI2_Export const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
FMI2_Export const char *fmi2GetVersion(void) { return fmi2Version; }

FMI2_Export fmi2Status fmi2SetDebugLogging(fmi2Component comp, fmi2Boolean on, size_t n,
                                           const fmi2String cats[]) {
    size_t i;
    GUARD(comp, "fmi2SetDebugLogging", ANY);
    c->log_events = on && n == 0;
    for (i = 0; on && i < n; i++)
        if (cats[i] != NULL && strcmp(cats[i], CAT_EVENTS) == 0) c->log_events = 1;
    return fmi2OK;
}

FMI2_Export fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid,
                                          fmi2String resources, const fmi2CallbackFunctions *f,
                                          fmi2Boolean visible, fmi2Boolean logging_on) {
    Policy *c;
    const char *who = name ? name : "BoltPolicy";
    (void)resources, (void)visible;
    if (f == NULL || f->logger == NULL || f->allocateMemory == NULL || f->freeMemory == NULL)
        return NULL;
    if (type != fmi2CoSimulation || guid == NULL || strcmp(guid, POLICY_GUID) != 0) {
        f->logger(f->componentEnvironment, who, fmi2Error, CAT_ERROR,
                  "fmi2Instantiate: co-simulation only, and the GUID must be this binary's");
        return NULL;
    }
    c = (Policy *)f->allocateMemory(1, sizeof(Policy));
    if (c == NULL) return NULL;
    snprintf(c->name, sizeof c->name, "%s", who);
    c->cb = *f;
    c->log_events = logging_on ? 1 : 0;
    reset_state(&c->s);
    return c;
}

FMI2_Export void fmi2FreeInstance(fmi2Component comp) {
    Policy *c = (Policy *)comp;
    if (c != NULL) c->cb.freeMemory(c);
}

FMI2_Export fmi2Status fmi2SetupExperiment(fmi2Component comp, fmi2Boolean tol_defined,
                                           fmi2Real tol, fmi2Real start, fmi2Boolean stop_defined,
                                           fmi2Real stop) {
    GUARD(comp, "fmi2SetupExperiment", M(MODE_INSTANTIATED));
    (void)tol_defined, (void)tol, (void)stop_defined, (void)stop;
    c->s.start = c->s.time = start;
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2EnterInitializationMode(fmi2Component comp) {
    GUARD(comp, "fmi2EnterInitializationMode", M(MODE_INSTANTIATED));
    c->s.mode = MODE_INIT;
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2ExitInitializationMode(fmi2Component comp) {
    int vr;
    GUARD(comp, "fmi2ExitInitializationMode", M(MODE_INIT));
    for (vr = VR_CLEARANCE; vr <= VR_PERIOD; vr++) {
        int positive = vr == VR_CLEARANCE || vr == VR_MAX_TILT || vr == VR_MAX_MOVE ||
                       vr == VR_TRAVEL;
        if (!isfinite(c->s.r[vr]) || (positive && !(c->s.r[vr] > 0.0)) || c->s.r[vr] < 0.0) {
            log_msg(c, fmi2Error, "fmi2ExitInitializationMode: %s = %g: expected a finite "
                    "number %s", NAMES[vr], c->s.r[vr], positive ? "> 0" : ">= 0");
            return fmi2Error;
        }
    }
    c->s.mode = MODE_STEP;
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2Terminate(fmi2Component comp) {
    GUARD(comp, "fmi2Terminate", M(MODE_STEP) | M(MODE_TERMINATED));
    c->s.mode = MODE_TERMINATED;
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2Reset(fmi2Component comp) {
    GUARD(comp, "fmi2Reset", ANY);
    reset_state(&c->s);
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2GetReal(fmi2Component comp, const fmi2ValueReference vr[], size_t n,
                                   fmi2Real value[]) {
    size_t i;
    GUARD(comp, "fmi2GetReal", ANY);
    for (i = 0; i < n; i++) {
        if (vr[i] >= N_REALS) {
            log_msg(c, fmi2Error, "fmi2GetReal: unknown value reference %u", vr[i]);
            return fmi2Error;
        }
        value[i] = c->s.r[vr[i]];
    }
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2SetReal(fmi2Component comp, const fmi2ValueReference vr[], size_t n,
                                   const fmi2Real value[]) {
    size_t i;
    GUARD(comp, "fmi2SetReal", M(MODE_INSTANTIATED) | M(MODE_INIT) | M(MODE_STEP));
    for (i = 0; i < n; i++) { /* check all first: a rejected call changes nothing */
        int input = vr[i] >= VR_IN && vr[i] < VR_SET;
        if (vr[i] >= VR_SET || (!input && c->s.mode == MODE_STEP)) {
            log_msg(c, fmi2Error, "fmi2SetReal: %s cannot be set now",
                    vr[i] < N_REALS ? NAMES[vr[i]] : "unknown value reference");
            return fmi2Error;
        }
    }
    for (i = 0; i < n; i++) c->s.r[vr[i]] = value[i];
    return fmi2OK;
}

static fmi2Status none(fmi2Component comp, size_t n) {
    Policy *c = (Policy *)comp;
    if (c == NULL) return fmi2Error;
    if (n == 0) return fmi2OK;
    log_msg(c, fmi2Error, "BoltPolicy has Real variables only");
    return fmi2Error;
}

FMI2_Export fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                      fmi2Integer v[]) { (void)vr, (void)v; return none(c, n); }
FMI2_Export fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                      fmi2Boolean v[]) { (void)vr, (void)v; return none(c, n); }
FMI2_Export fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                     fmi2String v[]) { (void)vr, (void)v; return none(c, n); }
FMI2_Export fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                      const fmi2Integer v[]) { (void)vr, (void)v; return none(c, n); }
FMI2_Export fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                      const fmi2Boolean v[]) { (void)vr, (void)v; return none(c, n); }
FMI2_Export fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                     const fmi2String v[]) { (void)vr, (void)v; return none(c, n); }

FMI2_Export fmi2Status fmi2GetFMUstate(fmi2Component comp, fmi2FMUstate *state) {
    GUARD(comp, "fmi2GetFMUstate", ANY);
    if (state == NULL) return fmi2Error;
    if (*state == NULL) *state = c->cb.allocateMemory(1, sizeof(State));
    if (*state == NULL) return fmi2Error;
    memcpy(*state, &c->s, sizeof(State));
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2SetFMUstate(fmi2Component comp, fmi2FMUstate state) {
    GUARD(comp, "fmi2SetFMUstate", ANY);
    if (state == NULL) return fmi2Error;
    memcpy(&c->s, state, sizeof(State));
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2FreeFMUstate(fmi2Component comp, fmi2FMUstate *state) {
    GUARD(comp, "fmi2FreeFMUstate", ANY);
    if (state != NULL && *state != NULL) {
        c->cb.freeMemory(*state);
        *state = NULL;
    }
    return fmi2OK;
}

static fmi2Status unsupported(fmi2Component comp, const char *fname) {
    Policy *c = (Policy *)comp;
    if (c != NULL) log_msg(c, fmi2Error, "%s: not supported by BoltPolicy", fname);
    return fmi2Error;
}

FMI2_Export fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *n) {
    (void)s, (void)n; return unsupported(c, "fmi2SerializedFMUstateSize");
}
FMI2_Export fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[],
                                             size_t n) {
    (void)s, (void)b, (void)n; return unsupported(c, "fmi2SerializeFMUstate");
}
FMI2_Export fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n,
                                               fmi2FMUstate *s) {
    (void)s, (void)b, (void)n; return unsupported(c, "fmi2DeSerializeFMUstate");
}
FMI2_Export fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[],
                                                    size_t nu, const fmi2ValueReference k[],
                                                    size_t nk, const fmi2Real dk[], fmi2Real du[]) {
    (void)u, (void)nu, (void)k, (void)nk, (void)dk, (void)du;
    return unsupported(c, "fmi2GetDirectionalDerivative");
}
FMI2_Export fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                                   size_t n, const fmi2Integer o[],
                                                   const fmi2Real v[]) {
    (void)vr, (void)n, (void)o, (void)v; return unsupported(c, "fmi2SetRealInputDerivatives");
}
FMI2_Export fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                                    size_t n, const fmi2Integer o[], fmi2Real v[]) {
    (void)vr, (void)n, (void)o, (void)v; return unsupported(c, "fmi2GetRealOutputDerivatives");
}

FMI2_Export fmi2Status fmi2DoStep(fmi2Component comp, fmi2Real t, fmi2Real h,
                                  fmi2Boolean no_set_prior) {
    int i;
    GUARD(comp, "fmi2DoStep", M(MODE_STEP));
    (void)no_set_prior;
    if (!(h > 0.0) || !isfinite(h) || !isfinite(t)) {
        log_msg(c, fmi2Error, "fmi2DoStep: h = %g at t = %g: expected finite t and h > 0", h, t);
        return fmi2Error;
    }
    for (i = 0; i < 4; i++) {
        if (!isfinite(c->s.r[VR_IN + i])) {
            log_msg(c, fmi2Error, "fmi2DoStep: %s = %g at t = %g is not finite",
                    NAMES[VR_IN + i], c->s.r[VR_IN + i], t);
            return fmi2Error;
        }
    }
    {   /* a decision at each sample instant; the slack absorbs an accumulated time */
        const double period = c->s.r[VR_PERIOD];
        const double next = c->s.start + (double)c->s.samples * period;
        if (period <= 0.0 || t >= next - 1e-6 * period) decide(&c->s);
        else for (i = 0; i < 2; i++) c->s.r[VR_MOVE + i] = 0.0;
    }
    c->s.time = t + h;
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2CancelStep(fmi2Component c) { return unsupported(c, "fmi2CancelStep"); }
FMI2_Export fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *v) {
    (void)s, (void)v; return c == NULL ? fmi2Error : fmi2Discard;
}
FMI2_Export fmi2Status fmi2GetRealStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Real *v) {
    GUARD(comp, "fmi2GetRealStatus", ANY);
    if (s != fmi2LastSuccessfulTime) return fmi2Discard;
    *v = c->s.time;
    return fmi2OK;
}
FMI2_Export fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s,
                                            fmi2Integer *v) {
    (void)s, (void)v; return c == NULL ? fmi2Error : fmi2Discard;
}
FMI2_Export fmi2Status fmi2GetBooleanStatus(fmi2Component comp, const fmi2StatusKind s,
                                            fmi2Boolean *v) {
    GUARD(comp, "fmi2GetBooleanStatus", ANY);
    if (s != fmi2Terminated) return fmi2Discard;
    *v = fmi2False;
    return fmi2OK;
}
FMI2_Export fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s,
                                           fmi2String *v) {
    (void)s, (void)v; return c == NULL ? fmi2Error : fmi2Discard;
}
