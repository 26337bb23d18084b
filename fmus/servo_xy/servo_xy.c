/* ServoXY: FMI 2.0 co-simulation FMU of the x-y servo stage that moves the tightening shaft.
 *
 * Each axis (x, y, independent) is a position loop with velocity and acceleration limits,
 * integrated with fixed sub-steps inside fmi2DoStep: the communication step h is split into
 * n = ceil(h / substep_s) equal sub-steps dt = h / n. Per sub-step:
 *
 *     e     = set - pos
 *     v_cmd = sign(e) * min(v_max, kp * |e|, v_brake(|e|))
 *     vel  += clamp(v_cmd - vel, -a_max * dt, +a_max * dt)
 *     pos  += vel * dt                                   (semi-implicit Euler)
 *
 * v_brake is the braking curve sqrt(2 a_max |e|) evaluated on the sub-step grid: the largest
 * speed from which braking at a_max, this sub-step included, stops within |e| under the same
 * Euler update. It differs from sqrt(2 a_max |e|) by at most a_max * dt / 2 (0.025 mm/s with the
 * defaults) and, unlike the continuous curve, can never overshoot the setpoint.
 *
 * Conventions (documented in modelDescription.xml as well):
 * - x0_mm / y0_mm are applied when initialisation ends; the stage starts at rest there.
 * - A setpoint that the environment has not set since instantiation (or fmi2Reset) defaults to
 *   the initial position when initialisation ends, so an unset input holds the stage still.
 * - A rejected fmi2DoStep (non-finite setpoint, h <= 0) returns fmi2Error before changing any
 *   state, logs the reason and leaves the instance usable (fmi2SetFMUstate or fmi2Reset).
 * - Error messages are always logged; debug messages only with loggingOn (category logEvents).
 * - No global state: any number of instances can live in one process.
 *
 * The FMI 2.0 functions, their mode checks and the FMU state (a struct copy, serialisable)
 * are the shared skeleton's (fmi2_skeleton.c); this file is the model.
 */
#include <math.h>
#include <string.h>

#include "fmi2_skeleton.h"
#include "servo_xy.h"

static const char *const NAMES[N_REALS] = {
    "kp_per_s", "v_max_mm_s", "a_max_mm_s2", "substep_s", "x0_mm", "y0_mm",
    "x_set_mm", "y_set_mm", "x_mm", "y_mm", "vx_mm_s", "vy_mm_s"};

static const Fmi2Causality CAUSALITY[N_REALS] = {
    FMI2_PARAMETER, FMI2_PARAMETER, FMI2_PARAMETER, FMI2_PARAMETER, FMI2_PARAMETER,
    FMI2_PARAMETER, FMI2_INPUT,     FMI2_INPUT,     FMI2_OUTPUT,    FMI2_OUTPUT,
    FMI2_OUTPUT,    FMI2_OUTPUT};

static const fmi2Real DEFAULTS[N_REALS] = {60.0, 20.0, 500.0, 1e-4, 0.0, 0.0,
                                           0.0,  0.0,  0.0,   0.0,  0.0, 0.0};

/* ---------------------------------------------------------------- the model */

/* The model's state as plain data (the skeleton adds mode and time to an FMU state). */
typedef struct {
    fmi2Real r[N_REALS]; /* variable values, indexed by value reference */
    int set_given[2];    /* x/y setpoint written by the environment since instantiate/reset */
} ServoState;

static void reset(void *state) {
    ServoState *s = state;
    memcpy(s->r, DEFAULTS, sizeof s->r);
    s->set_given[0] = s->set_given[1] = 0;
}

/* Largest speed from which braking at a (this sub-step included) stops within distance e
 * under the semi-implicit Euler update: the inverse of D(v) = dt * sum_j max(0, v - j a dt),
 * which is piecewise linear in v with D(n a dt) = a dt^2 n (n + 1) / 2. */
static double braking_speed(double e, double a, double dt) {
    double n = floor(0.5 * (sqrt(1.0 + 8.0 * e / (a * dt * dt)) - 1.0));
    return (e / dt + 0.5 * a * dt * n * (n + 1.0)) / (n + 1.0);
}

static void axis_step(const ServoState *s, double set, double *pos, double *vel, long n,
                      double dt) {
    const double kp = s->r[VR_KP], v_max = s->r[VR_VMAX], a_max = s->r[VR_AMAX];
    const double dv_max = a_max * dt;
    double p = *pos, v = *vel;
    long i;
    for (i = 0; i < n; i++) {
        double e = set - p, ae = fabs(e);
        double v_cmd = fmin(v_max, fmin(kp * ae, braking_speed(ae, a_max, dt)));
        double dv = (e < 0.0 ? -v_cmd : v_cmd) - v;
        if (dv > dv_max) dv = dv_max;
        if (dv < -dv_max) dv = -dv_max;
        v += dv;
        p += v * dt;
    }
    *pos = p;
    *vel = v;
}

static int check_parameters(const Fmi2Instance *fmu) {
    const ServoState *s = fmu->state;
    int vr;
    for (vr = VR_KP; vr <= VR_SUBSTEP; vr++) {
        if (!(isfinite(s->r[vr]) && s->r[vr] > 0.0)) {
            fmi2_log(fmu, fmi2Error, "fmi2ExitInitializationMode: %s = %g must be finite and > 0",
                     NAMES[vr], s->r[vr]);
            return 0;
        }
    }
    for (vr = VR_X0; vr <= VR_Y0; vr++) {
        if (!isfinite(s->r[vr])) {
            fmi2_log(fmu, fmi2Error, "fmi2ExitInitializationMode: %s = %g must be finite",
                     NAMES[vr], s->r[vr]);
            return 0;
        }
    }
    return 1;
}

static fmi2Status exit_initialization(Fmi2Instance *fmu) {
    ServoState *s = fmu->state;
    int i;
    if (!check_parameters(fmu)) return fmi2Error;
    for (i = 0; i < 2; i++) {
        s->r[VR_X + i] = s->r[VR_X0 + i];
        s->r[VR_VX + i] = 0.0;
        if (!s->set_given[i]) s->r[VR_XSET + i] = s->r[VR_X0 + i];
    }
    fmi2_log(fmu, fmi2OK, "fmi2ExitInitializationMode: start at (%g, %g) mm", s->r[VR_X],
             s->r[VR_Y]);
    return fmi2OK;
}

/* Before initialisation ends the outputs report what exitInitializationMode will apply. */
static fmi2Real get_real(const Fmi2Instance *fmu, fmi2ValueReference vr) {
    const ServoState *s = fmu->state;
    if (fmu->life.mode == FMI2_STEP || fmu->life.mode == FMI2_TERMINATED) return s->r[vr];
    switch (vr) {
    case VR_X:
    case VR_Y:
        return s->r[VR_X0 + (vr - VR_X)];
    case VR_VX:
    case VR_VY:
        return 0.0;
    case VR_XSET:
    case VR_YSET:
        return s->set_given[vr - VR_XSET] ? s->r[vr] : s->r[VR_X0 + (vr - VR_XSET)];
    default:
        return s->r[vr];
    }
}

static void set_real(Fmi2Instance *fmu, fmi2ValueReference vr, fmi2Real value) {
    ServoState *s = fmu->state;
    s->r[vr] = value;
    if (vr == VR_XSET || vr == VR_YSET) s->set_given[vr - VR_XSET] = 1;
}

static fmi2Status do_step(Fmi2Instance *fmu, fmi2Real t, fmi2Real h) {
    ServoState *s = fmu->state;
    double ratio, dt;
    long n;
    int i;
    for (i = 0; i < 2; i++) {
        if (!isfinite(s->r[VR_XSET + i])) {
            fmi2_log(fmu, fmi2Error, "fmi2DoStep: %s = %g at t = %g is not a finite setpoint",
                     NAMES[VR_XSET + i], s->r[VR_XSET + i], t);
            return fmi2Error;
        }
    }
    /* The relative slack keeps h = 10 * substep at 10 sub-steps despite rounding of h. */
    ratio = h / s->r[VR_SUBSTEP];
    if (ratio > 1e9) {
        fmi2_log(fmu, fmi2Error, "fmi2DoStep: h = %g needs more than 1e9 sub-steps of %g s", h,
                 s->r[VR_SUBSTEP]);
        return fmi2Error;
    }
    n = (long)ceil(ratio * (1.0 - 1e-12));
    if (n < 1) n = 1;
    dt = h / (double)n;
    for (i = 0; i < 2; i++)
        axis_step(s, s->r[VR_XSET + i], &s->r[VR_X + i], &s->r[VR_VX + i], n, dt);
    return fmi2OK;
}

static const char *const LOG_CATEGORIES[] = {"logEvents", "logStatusError", NULL};

const Fmi2Model fmi2_model = {
    .identifier = SERVO_XY_MODEL_ID,
    .guid = SERVO_XY_GUID,
    .log_categories = LOG_CATEGORIES,
    .n_reals = N_REALS,
    .real_names = NAMES,
    .real_causality = CAUSALITY,
    .n_integers = 0,
    .state_size = sizeof(ServoState),
    .state_tag = "SERVOXY",
    .state_version = 2, /* 2: mode and time moved into the skeleton's part of the state */
    .reset = reset,
    .exit_initialization = exit_initialization,
    .do_step = do_step,
    .get_real = get_real,
    .set_real = set_real,
};
