/* Faulty: a tiny FMI 2.0 co-simulation FMU that injects one kind of fault on purpose, for
 * testing how the master and the FMU layer handle failing FMUs.
 *
 * Normal behaviour: y is a sample-and-hold of u. fmi2ExitInitializationMode sets y = u, and
 * every fmi2DoStep sets y to the u it was called with (no direct feedthrough: fmi2SetReal on u
 * does not change y until the next step).
 *
 * Fault: the first and every later fmi2DoStep whose communication point t is at or after
 * fault_time_s (t >= fault_time_s - 1e-9 h, so that rounding of t on the master's grid cannot
 * move the fault by a step) does what fault_kind says:
 *
 *   0  nothing (default; fault_time_s defaults to 1e9 s, i.e. never)
 *   1  returns fmi2Discard; the step is not taken (time and y unchanged), the instance stays
 *      usable; retrying at t >= fault_time_s discards again
 *   2  returns fmi2Error; the instance goes to the Error state, where only fmi2Get*,
 *      fmi2SetFMUstate, fmi2FreeFMUstate, fmi2Reset and fmi2FreeInstance are allowed
 *   3  returns fmi2OK but sets y = NaN: the caller has to notice by itself
 *   4  returns fmi2Fatal; the instance goes to the Fatal state, where every call but
 *      fmi2FreeInstance returns fmi2Fatal
 *   5  calls abort(): the process dies (run it in a subprocess)
 *
 * Each injected fault is logged, whatever loggingOn says, with the status it stands for
 * (kind 3 as a warning, kind 5 as fatal) before the function returns or aborts.
 *
 * Input checks are not faults: a non-finite u or a step size h <= 0 returns fmi2Error before
 * changing any state and leaves the instance usable, as ServoXY does.
 *
 * FMU state: canGetAndSetFMUstate="true" (a plain struct copy, including the life-cycle state,
 * so restoring a snapshot taken before an fmi2Error makes the instance usable again);
 * canSerializeFMUstate="false".
 *
 * No global state: any number of instances can live in one process.
 *
 * The FMI 2.0 functions, their mode checks (the Error and Fatal states included) and the FMU
 * state are the shared skeleton's (fmi2_skeleton.c); this file is the model and its faults.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "faulty.h"
#include "fmi2_skeleton.h"

static const char *const FAULT_NAMES[N_FAULT_KINDS] = {
    "none", "fmi2Discard", "fmi2Error", "NaN output", "fmi2Fatal", "abort()"};

static const char *const REAL_NAMES[N_REALS] = {"fault_time_s", "u", "y"};
static const Fmi2Causality CAUSALITY[N_REALS] = {FMI2_PARAMETER, FMI2_INPUT, FMI2_OUTPUT};

static const fmi2Real REAL_DEFAULTS[N_REALS] = {1e9, 0.0, 0.0};
static const fmi2Integer INTEGER_DEFAULTS[N_INTEGERS] = {FAULT_NONE};

/* The model's state as plain data (the skeleton adds mode and time to an FMU state). */
typedef struct {
    fmi2Real r[N_REALS];
    fmi2Integer i[N_INTEGERS];
} FaultyState;

static void reset(void *state) {
    FaultyState *s = state;
    memcpy(s->r, REAL_DEFAULTS, sizeof s->r);
    memcpy(s->i, INTEGER_DEFAULTS, sizeof s->i);
}

static fmi2Status exit_initialization(Fmi2Instance *fmu) {
    FaultyState *s = fmu->state;
    fmi2Integer kind = s->i[VR_FAULT_KIND];
    if (kind < 0 || kind >= N_FAULT_KINDS) {
        fmi2_log(fmu, fmi2Error, "fmi2ExitInitializationMode: fault_kind = %d must be 0..%d",
                 (int)kind, N_FAULT_KINDS - 1);
        return fmi2Error;
    }
    if (isnan(s->r[VR_FAULT_TIME])) {
        fmi2_log(fmu, fmi2Error, "fmi2ExitInitializationMode: fault_time_s is NaN");
        return fmi2Error;
    }
    if (!isfinite(s->r[VR_U])) {
        fmi2_log(fmu, fmi2Error, "fmi2ExitInitializationMode: u = %g is not finite", s->r[VR_U]);
        return fmi2Error;
    }
    s->r[VR_Y] = s->r[VR_U];
    fmi2_log(fmu, fmi2OK, "fmi2ExitInitializationMode: fault %d (%s) at t >= %g s", (int)kind,
             FAULT_NAMES[kind], s->r[VR_FAULT_TIME]);
    return fmi2OK;
}

static fmi2Real get_real(const Fmi2Instance *fmu, fmi2ValueReference vr) {
    const FaultyState *s = fmu->state;
    /* Until initialisation ends, y reports what fmi2ExitInitializationMode will apply. */
    if (vr == VR_Y && (fmu->life.mode == FMI2_INSTANTIATED || fmu->life.mode == FMI2_INIT))
        return s->r[VR_U];
    return s->r[vr];
}

static void set_real(Fmi2Instance *fmu, fmi2ValueReference vr, fmi2Real value) {
    ((FaultyState *)fmu->state)->r[vr] = value;
}

static fmi2Integer get_integer(const Fmi2Instance *fmu, fmi2ValueReference vr) {
    return ((const FaultyState *)fmu->state)->i[vr];
}

static void set_integer(Fmi2Instance *fmu, fmi2ValueReference vr, fmi2Integer value) {
    ((FaultyState *)fmu->state)->i[vr] = value;
}

/* t and h are checked by the skeleton, which advances the time on fmi2OK (fault 3 too). */
static fmi2Status do_step(Fmi2Instance *fmu, fmi2Real t, fmi2Real h) {
    FaultyState *s = fmu->state;
    const fmi2Integer kind = s->i[VR_FAULT_KIND];
    const double fault_time = s->r[VR_FAULT_TIME];
    if (!isfinite(s->r[VR_U])) {
        fmi2_log(fmu, fmi2Error, "fmi2DoStep: u = %g at t = %g is not finite", s->r[VR_U], t);
        return fmi2Error;
    }
    if (kind != FAULT_NONE && t >= fault_time - 1e-9 * h) {
        switch (kind) {
        case FAULT_DISCARD:
            fmi2_log(fmu, fmi2Discard, "fmi2DoStep: injected fault 1 (fmi2Discard) at t = %.9g s "
                                       "(fault_time_s = %.9g): step not taken", t, fault_time);
            return fmi2Discard;
        case FAULT_ERROR:
            fmi2_log(fmu, fmi2Error, "fmi2DoStep: injected fault 2 (fmi2Error) at t = %.9g s "
                                     "(fault_time_s = %.9g)", t, fault_time);
            fmu->life.mode = FMI2_ERROR;
            return fmi2Error;
        case FAULT_NAN:
            fmi2_log(fmu, fmi2Warning, "fmi2DoStep: injected fault 3 (NaN output) at t = %.9g s "
                                       "(fault_time_s = %.9g): y = NaN", t, fault_time);
            s->r[VR_Y] = NAN;
            return fmi2OK;
        case FAULT_FATAL:
            fmi2_log(fmu, fmi2Fatal, "fmi2DoStep: injected fault 4 (fmi2Fatal) at t = %.9g s "
                                     "(fault_time_s = %.9g)", t, fault_time);
            fmu->life.mode = FMI2_FATAL;
            return fmi2Fatal;
        case FAULT_ABORT:
        default: /* exit_initialization admits 0..5 only */
            fmi2_log(fmu, fmi2Fatal, "fmi2DoStep: injected fault 5 (abort) at t = %.9g s "
                                     "(fault_time_s = %.9g): aborting the process", t, fault_time);
            fflush(NULL);
            abort();
        }
    }
    s->r[VR_Y] = s->r[VR_U];
    return fmi2OK;
}

static const char *const LOG_CATEGORIES[] = {"logEvents", "logStatusWarning", "logStatusDiscard",
                                             "logStatusError", "logStatusFatal", NULL};

const Fmi2Model fmi2_model = {
    .identifier = FAULTY_MODEL_ID,
    .guid = FAULTY_GUID,
    .log_categories = LOG_CATEGORIES,
    .n_reals = N_REALS,
    .real_names = REAL_NAMES,
    .real_causality = CAUSALITY,
    .n_integers = N_INTEGERS,
    .state_size = sizeof(FaultyState),
    .state_tag = NULL, /* canSerializeFMUstate="false" */
    .reset = reset,
    .exit_initialization = exit_initialization,
    .do_step = do_step,
    .get_real = get_real,
    .set_real = set_real,
    .get_integer = get_integer,
    .set_integer = set_integer,
};
