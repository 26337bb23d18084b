/* The FMI 2.0 co-simulation functions of ServoXY, Faulty and BoltPolicy, on the model each
 * defines as `fmi2_model` (see fmi2_skeleton.h for what the skeleton guarantees). */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <string.h>

#include "fmi2_skeleton.h"

#define CAT_EVENTS "logEvents"
#define CAT_WARNING "logStatusWarning"
#define CAT_DISCARD "logStatusDiscard"
#define CAT_ERROR "logStatusError"
#define CAT_FATAL "logStatusFatal"

#define IN(mode) (1u << (mode))
#define USABLE (IN(FMI2_INSTANTIATED) | IN(FMI2_INIT) | IN(FMI2_STEP) | IN(FMI2_TERMINATED))
#define ALIVE (USABLE | IN(FMI2_ERROR)) /* every mode but Fatal */

static const char *const MODE_NAMES[FMI2_N_MODES] = {
    "Instantiated", "InitializationMode", "StepMode", "Terminated", "Error", "Fatal"};

/* ---------------------------------------------------------------- logging and checks */

static const char *category_of(fmi2Status status) {
    switch (status) {
    case fmi2OK:
        return CAT_EVENTS;
    case fmi2Warning:
        return CAT_WARNING;
    case fmi2Discard:
        return CAT_DISCARD;
    case fmi2Fatal:
        return CAT_FATAL;
    default:
        return CAT_ERROR;
    }
}

/* Formats here and hands the logger a message without '%' directives, so importers that
 * do not expand printf arguments (e.g. a Python logger) still receive the full text. */
static void emit(const fmi2CallbackFunctions *cb, const char *name, fmi2Status status,
                 const char *fmt, va_list ap) {
    char buf[512], esc[1024];
    size_t i, j = 0;
    vsnprintf(buf, sizeof buf, fmt, ap);
    for (i = 0; buf[i] != '\0' && j + 2 < sizeof esc; i++) {
        if (buf[i] == '%') esc[j++] = '%';
        esc[j++] = buf[i];
    }
    esc[j] = '\0';
    cb->logger(cb->componentEnvironment, name, status, category_of(status), esc);
}

void fmi2_log(const Fmi2Instance *fmu, fmi2Status status, const char *fmt, ...) {
    va_list ap;
    if (status == fmi2OK && !fmu->log_events) return;
    va_start(ap, fmt);
    emit(&fmu->cb, fmu->name, status, fmt, ap);
    va_end(ap);
}

/* An fmi2Instantiate error, before there is an instance to log with. */
static void instantiate_error(const fmi2CallbackFunctions *cb, const char *who,
                              const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    emit(cb, who, fmi2Error, fmt, ap);
    va_end(ap);
}

/* 1 if the call is allowed in the current mode; otherwise logs why and returns 0. */
static int allowed(const Fmi2Instance *fmu, const char *fname, unsigned modes) {
    if (fmu == NULL) return 0;
    if (modes & IN(fmu->life.mode)) return 1;
    if (fmu->life.mode == FMI2_FATAL) /* only Faulty's injected fmi2Fatal leads here */
        fmi2_log(fmu, fmi2Fatal, "%s: the instance is in the Fatal state after an injected "
                                 "fault; only fmi2FreeInstance is allowed", fname);
    else
        fmi2_log(fmu, fmi2Error, "%s: not allowed in %s", fname, MODE_NAMES[fmu->life.mode]);
    return 0;
}

/* What a refused call returns: fmi2Fatal in the Fatal state, fmi2Error otherwise. */
static fmi2Status refused(const Fmi2Instance *fmu) {
    return (fmu != NULL && fmu->life.mode == FMI2_FATAL) ? fmi2Fatal : fmi2Error;
}

static fmi2Status unsupported(Fmi2Instance *fmu, const char *fname, const char *why) {
    if (!allowed(fmu, fname, ALIVE)) return refused(fmu);
    fmi2_log(fmu, fmi2Error, "%s: not supported (%s)", fname, why);
    return fmi2Error;
}

static void reset(Fmi2Instance *fmu) {
    fmu->life.mode = FMI2_INSTANTIATED;
    fmu->life.time = 0.0;
    fmi2_model.reset(fmu->state);
}

/* ---------------------------------------------------------------- inquiry, logging */

FMI2_Export const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

FMI2_Export const char *fmi2GetVersion(void) { return fmi2Version; }

static int known_category(const char *category) {
    const char *const *known;
    for (known = fmi2_model.log_categories; category != NULL && *known != NULL; known++)
        if (strcmp(category, *known) == 0) return 1;
    return 0;
}

FMI2_Export fmi2Status fmi2SetDebugLogging(fmi2Component comp, fmi2Boolean loggingOn,
                                           size_t nCategories, const fmi2String categories[]) {
    Fmi2Instance *fmu = comp;
    size_t i;
    if (!allowed(fmu, "fmi2SetDebugLogging", ALIVE)) return refused(fmu);
    if (nCategories > 0 && categories == NULL) {
        fmi2_log(fmu, fmi2Error, "fmi2SetDebugLogging: %u categories but no array",
                 (unsigned)nCategories);
        return fmi2Error;
    }
    for (i = 0; i < nCategories; i++) {
        if (!known_category(categories[i])) {
            fmi2_log(fmu, fmi2Error, "fmi2SetDebugLogging: unknown log category '%s'",
                     categories[i] ? categories[i] : "(null)");
            return fmi2Error;
        }
    }
    /* Everything but fmi2OK is always reported; the only switchable category is logEvents. */
    fmu->log_events = loggingOn && nCategories == 0;
    for (i = 0; loggingOn && i < nCategories; i++)
        if (strcmp(categories[i], CAT_EVENTS) == 0) fmu->log_events = 1;
    return fmi2OK;
}

/* ---------------------------------------------------------------- life cycle */

FMI2_Export fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType,
                                          fmi2String fmuGUID, fmi2String fmuResourceLocation,
                                          const fmi2CallbackFunctions *functions,
                                          fmi2Boolean visible, fmi2Boolean loggingOn) {
    Fmi2Instance *fmu;
    const char *who = instanceName ? instanceName : fmi2_model.identifier;
    (void)fmuResourceLocation;
    (void)visible;
    if (functions == NULL || functions->logger == NULL || functions->allocateMemory == NULL ||
        functions->freeMemory == NULL)
        return NULL;
    if (instanceName == NULL || instanceName[0] == '\0') {
        instantiate_error(functions, who, "fmi2Instantiate: the instance name must not be empty");
        return NULL;
    }
    if (fmuType != fmi2CoSimulation) {
        instantiate_error(functions, who, "fmi2Instantiate: %s supports co-simulation only",
                          fmi2_model.identifier);
        return NULL;
    }
    if (fmuGUID == NULL || strcmp(fmuGUID, fmi2_model.guid) != 0) {
        instantiate_error(functions, who, "fmi2Instantiate: GUID does not match this binary");
        return NULL;
    }
    fmu = (Fmi2Instance *)functions->allocateMemory(1, sizeof(Fmi2Instance));
    if (fmu == NULL) return NULL;
    fmu->name = (char *)functions->allocateMemory(strlen(instanceName) + 1, 1);
    fmu->state = functions->allocateMemory(1, fmi2_model.state_size);
    if (fmu->name == NULL || fmu->state == NULL) {
        functions->freeMemory(fmu->name); /* freeMemory(NULL) does nothing, as free */
        functions->freeMemory(fmu->state);
        functions->freeMemory(fmu);
        return NULL;
    }
    strcpy(fmu->name, instanceName);
    fmu->cb = *functions;
    fmu->log_events = loggingOn ? 1 : 0;
    reset(fmu);
    fmi2_log(fmu, fmi2OK, "fmi2Instantiate: instance created");
    return fmu;
}

FMI2_Export void fmi2FreeInstance(fmi2Component comp) {
    Fmi2Instance *fmu = comp;
    fmi2CallbackFreeMemory release;
    if (fmu == NULL) return;
    release = fmu->cb.freeMemory;
    release(fmu->state);
    release(fmu->name);
    release(fmu);
}

FMI2_Export fmi2Status fmi2SetupExperiment(fmi2Component comp, fmi2Boolean toleranceDefined,
                                           fmi2Real tolerance, fmi2Real startTime,
                                           fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    Fmi2Instance *fmu = comp;
    (void)toleranceDefined, (void)tolerance, (void)stopTimeDefined, (void)stopTime;
    if (!allowed(fmu, "fmi2SetupExperiment", IN(FMI2_INSTANTIATED))) return refused(fmu);
    if (!isfinite(startTime)) {
        fmi2_log(fmu, fmi2Error, "fmi2SetupExperiment: start time %g is not finite", startTime);
        return fmi2Error;
    }
    fmu->life.time = startTime;
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2EnterInitializationMode(fmi2Component comp) {
    Fmi2Instance *fmu = comp;
    if (!allowed(fmu, "fmi2EnterInitializationMode", IN(FMI2_INSTANTIATED))) return refused(fmu);
    fmu->life.mode = FMI2_INIT;
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2ExitInitializationMode(fmi2Component comp) {
    Fmi2Instance *fmu = comp;
    fmi2Status status;
    if (!allowed(fmu, "fmi2ExitInitializationMode", IN(FMI2_INIT))) return refused(fmu);
    status = fmi2_model.exit_initialization(fmu);
    if (status == fmi2OK) fmu->life.mode = FMI2_STEP;
    return status;
}

FMI2_Export fmi2Status fmi2Terminate(fmi2Component comp) {
    Fmi2Instance *fmu = comp;
    if (!allowed(fmu, "fmi2Terminate", IN(FMI2_STEP) | IN(FMI2_TERMINATED))) return refused(fmu);
    fmu->life.mode = FMI2_TERMINATED;
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2Reset(fmi2Component comp) {
    Fmi2Instance *fmu = comp;
    if (!allowed(fmu, "fmi2Reset", ALIVE)) return refused(fmu);
    reset(fmu);
    fmi2_log(fmu, fmi2OK, "fmi2Reset: back to the instantiated state");
    return fmi2OK;
}

/* ---------------------------------------------------------------- get / set */

/* 1 if every value reference is below n; otherwise logs the first unknown one, returns 0. */
static int known_refs(Fmi2Instance *fmu, const char *fname, const fmi2ValueReference vr[],
                      size_t nvr, unsigned n) {
    size_t i;
    for (i = 0; i < nvr; i++) {
        if (vr[i] >= n) {
            fmi2_log(fmu, fmi2Error, "%s: unknown value reference %u", fname, vr[i]);
            return 0;
        }
    }
    return 1;
}

FMI2_Export fmi2Status fmi2GetReal(fmi2Component comp, const fmi2ValueReference vr[],
                                   size_t nvr, fmi2Real value[]) {
    Fmi2Instance *fmu = comp;
    size_t i;
    if (!allowed(fmu, "fmi2GetReal", ALIVE)) return refused(fmu);
    if (!known_refs(fmu, "fmi2GetReal", vr, nvr, fmi2_model.n_reals)) return fmi2Error;
    for (i = 0; i < nvr; i++) value[i] = fmi2_model.get_real(fmu, vr[i]);
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2SetReal(fmi2Component comp, const fmi2ValueReference vr[],
                                   size_t nvr, const fmi2Real value[]) {
    Fmi2Instance *fmu = comp;
    size_t i;
    if (!allowed(fmu, "fmi2SetReal", IN(FMI2_INSTANTIATED) | IN(FMI2_INIT) | IN(FMI2_STEP)))
        return refused(fmu);
    /* Check every reference first so a rejected call changes nothing. */
    if (!known_refs(fmu, "fmi2SetReal", vr, nvr, fmi2_model.n_reals)) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        if (fmi2_model.real_causality[vr[i]] == FMI2_OUTPUT) {
            fmi2_log(fmu, fmi2Error, "fmi2SetReal: %s is an output and cannot be set",
                     fmi2_model.real_names[vr[i]]);
            return fmi2Error;
        }
        if (fmi2_model.real_causality[vr[i]] == FMI2_PARAMETER &&
            fmu->life.mode == FMI2_STEP) {
            fmi2_log(fmu, fmi2Error,
                     "fmi2SetReal: %s has variability fixed; set it before "
                     "fmi2ExitInitializationMode",
                     fmi2_model.real_names[vr[i]]);
            return fmi2Error;
        }
    }
    for (i = 0; i < nvr; i++) fmi2_model.set_real(fmu, vr[i], value[i]);
    return fmi2OK;
}

/* fmi2Get/Set of a type the model has no variables of. */
static fmi2Status no_variables(Fmi2Instance *fmu, const char *fname, const char *type,
                               const fmi2ValueReference vr[], size_t nvr) {
    if (!allowed(fmu, fname, ALIVE)) return refused(fmu);
    if (nvr == 0) return fmi2OK;
    fmi2_log(fmu, fmi2Error, "%s: %s has no %s variables (value reference %u)", fname,
             fmi2_model.identifier, type, vr[0]);
    return fmi2Error;
}

FMI2_Export fmi2Status fmi2GetInteger(fmi2Component comp, const fmi2ValueReference vr[],
                                      size_t nvr, fmi2Integer value[]) {
    Fmi2Instance *fmu = comp;
    size_t i;
    if (fmi2_model.n_integers == 0) return no_variables(fmu, "fmi2GetInteger", "Integer", vr, nvr);
    if (!allowed(fmu, "fmi2GetInteger", ALIVE)) return refused(fmu);
    if (!known_refs(fmu, "fmi2GetInteger", vr, nvr, fmi2_model.n_integers)) return fmi2Error;
    for (i = 0; i < nvr; i++) value[i] = fmi2_model.get_integer(fmu, vr[i]);
    return fmi2OK;
}

/* Integer variables are parameters: they can be set until initialisation ends. */
FMI2_Export fmi2Status fmi2SetInteger(fmi2Component comp, const fmi2ValueReference vr[],
                                      size_t nvr, const fmi2Integer value[]) {
    Fmi2Instance *fmu = comp;
    size_t i;
    if (fmi2_model.n_integers == 0) return no_variables(fmu, "fmi2SetInteger", "Integer", vr, nvr);
    if (!allowed(fmu, "fmi2SetInteger", IN(FMI2_INSTANTIATED) | IN(FMI2_INIT)))
        return refused(fmu);
    if (!known_refs(fmu, "fmi2SetInteger", vr, nvr, fmi2_model.n_integers)) return fmi2Error;
    for (i = 0; i < nvr; i++) fmi2_model.set_integer(fmu, vr[i], value[i]);
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2GetBoolean(fmi2Component comp, const fmi2ValueReference vr[],
                                      size_t nvr, fmi2Boolean value[]) {
    (void)value;
    return no_variables(comp, "fmi2GetBoolean", "Boolean", vr, nvr);
}

FMI2_Export fmi2Status fmi2GetString(fmi2Component comp, const fmi2ValueReference vr[],
                                     size_t nvr, fmi2String value[]) {
    (void)value;
    return no_variables(comp, "fmi2GetString", "String", vr, nvr);
}

FMI2_Export fmi2Status fmi2SetBoolean(fmi2Component comp, const fmi2ValueReference vr[],
                                      size_t nvr, const fmi2Boolean value[]) {
    (void)value;
    return no_variables(comp, "fmi2SetBoolean", "Boolean", vr, nvr);
}

FMI2_Export fmi2Status fmi2SetString(fmi2Component comp, const fmi2ValueReference vr[],
                                     size_t nvr, const fmi2String value[]) {
    (void)value;
    return no_variables(comp, "fmi2SetString", "String", vr, nvr);
}

/* ---------------------------------------------------------------- FMU state */

/* An FMU state is one block: the life cycle, then a copy of the model's state. */
static size_t snapshot_size(void) { return sizeof(Fmi2LifeCycle) + fmi2_model.state_size; }

static void save(const Fmi2Instance *fmu, unsigned char *snapshot) {
    memcpy(snapshot, &fmu->life, sizeof(Fmi2LifeCycle));
    memcpy(snapshot + sizeof(Fmi2LifeCycle), fmu->state, fmi2_model.state_size);
}

static void restore(Fmi2Instance *fmu, const unsigned char *snapshot) {
    memcpy(&fmu->life, snapshot, sizeof(Fmi2LifeCycle));
    memcpy(fmu->state, snapshot + sizeof(Fmi2LifeCycle), fmi2_model.state_size);
}

FMI2_Export fmi2Status fmi2GetFMUstate(fmi2Component comp, fmi2FMUstate *FMUstate) {
    Fmi2Instance *fmu = comp;
    /* FMI 2.0: a state is only taken in a non-erroneous state */
    if (!allowed(fmu, "fmi2GetFMUstate", USABLE)) return refused(fmu);
    if (FMUstate == NULL) return fmi2Error;
    if (*FMUstate == NULL) { /* a non-NULL state is overwritten in place, as FMI allows */
        *FMUstate = fmu->cb.allocateMemory(1, snapshot_size());
        if (*FMUstate == NULL) {
            fmi2_log(fmu, fmi2Error, "fmi2GetFMUstate: out of memory");
            return fmi2Error;
        }
    }
    save(fmu, *FMUstate);
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2SetFMUstate(fmi2Component comp, fmi2FMUstate FMUstate) {
    Fmi2Instance *fmu = comp;
    if (!allowed(fmu, "fmi2SetFMUstate", ALIVE)) return refused(fmu);
    if (FMUstate == NULL) {
        fmi2_log(fmu, fmi2Error, "fmi2SetFMUstate: the state is NULL");
        return fmi2Error;
    }
    restore(fmu, FMUstate);
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2FreeFMUstate(fmi2Component comp, fmi2FMUstate *FMUstate) {
    Fmi2Instance *fmu = comp;
    if (!allowed(fmu, "fmi2FreeFMUstate", ALIVE)) return refused(fmu);
    if (FMUstate == NULL || *FMUstate == NULL) return fmi2OK;
    fmu->cb.freeMemory(*FMUstate);
    *FMUstate = NULL;
    return fmi2OK;
}

/* Serialized FMU state: this header followed by the FMU state block. */
typedef struct {
    char tag[8];
    uint32_t version;
    uint32_t size;
} StateHeader;

static StateHeader state_header(void) {
    StateHeader h;
    size_t n = strlen(fmi2_model.state_tag);
    memset(&h, 0, sizeof h); /* a shorter tag is padded with NULs */
    memcpy(h.tag, fmi2_model.state_tag, n < sizeof h.tag ? n : sizeof h.tag);
    h.version = fmi2_model.state_version;
    h.size = (uint32_t)snapshot_size();
    return h;
}

static size_t serialized_size(void) { return sizeof(StateHeader) + snapshot_size(); }

FMI2_Export fmi2Status fmi2SerializedFMUstateSize(fmi2Component comp, fmi2FMUstate FMUstate,
                                                  size_t *size) {
    Fmi2Instance *fmu = comp;
    (void)FMUstate;
    if (fmi2_model.state_tag == NULL)
        return unsupported(fmu, "fmi2SerializedFMUstateSize", "canSerializeFMUstate=false");
    if (!allowed(fmu, "fmi2SerializedFMUstateSize", ALIVE)) return refused(fmu);
    if (size == NULL) {
        fmi2_log(fmu, fmi2Error, "fmi2SerializedFMUstateSize: size is NULL");
        return fmi2Error;
    }
    *size = serialized_size();
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2SerializeFMUstate(fmi2Component comp, fmi2FMUstate FMUstate,
                                             fmi2Byte serializedState[], size_t size) {
    Fmi2Instance *fmu = comp;
    StateHeader h;
    if (fmi2_model.state_tag == NULL)
        return unsupported(fmu, "fmi2SerializeFMUstate", "canSerializeFMUstate=false");
    if (!allowed(fmu, "fmi2SerializeFMUstate", ALIVE)) return refused(fmu);
    if (FMUstate == NULL || size < serialized_size()) {
        fmi2_log(fmu, fmi2Error, "fmi2SerializeFMUstate: need a state and %u bytes, got %u",
                 (unsigned)serialized_size(), (unsigned)size);
        return fmi2Error;
    }
    h = state_header();
    memcpy(serializedState, &h, sizeof h);
    memcpy(serializedState + sizeof h, FMUstate, snapshot_size());
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2DeSerializeFMUstate(fmi2Component comp,
                                               const fmi2Byte serializedState[], size_t size,
                                               fmi2FMUstate *FMUstate) {
    Fmi2Instance *fmu = comp;
    StateHeader h, want;
    Fmi2LifeCycle life;
    if (fmi2_model.state_tag == NULL)
        return unsupported(fmu, "fmi2DeSerializeFMUstate", "canSerializeFMUstate=false");
    if (!allowed(fmu, "fmi2DeSerializeFMUstate", ALIVE)) return refused(fmu);
    if (FMUstate == NULL || serializedState == NULL) {
        fmi2_log(fmu, fmi2Error, "fmi2DeSerializeFMUstate: the bytes or the state is NULL");
        return fmi2Error;
    }
    want = state_header();
    if (size >= sizeof h) memcpy(&h, serializedState, sizeof h);
    if (size != serialized_size() || memcmp(&h, &want, sizeof h) != 0) {
        fmi2_log(fmu, fmi2Error, "fmi2DeSerializeFMUstate: not a %s state of this version",
                 fmi2_model.identifier);
        return fmi2Error;
    }
    memcpy(&life, serializedState + sizeof h, sizeof life);
    /* a state is only ever taken in a usable mode at a finite time: anything else is not
     * one of ours (and an out-of-range mode would index past the mode names) */
    if (life.mode < FMI2_INSTANTIATED || life.mode > FMI2_TERMINATED || !isfinite(life.time)) {
        fmi2_log(fmu, fmi2Error, "fmi2DeSerializeFMUstate: corrupt state (mode %d, time %g)",
                 life.mode, life.time);
        return fmi2Error;
    }
    if (*FMUstate == NULL) *FMUstate = fmu->cb.allocateMemory(1, snapshot_size());
    if (*FMUstate == NULL) {
        fmi2_log(fmu, fmi2Error, "fmi2DeSerializeFMUstate: out of memory");
        return fmi2Error;
    }
    memcpy(*FMUstate, serializedState + sizeof h, snapshot_size());
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2GetDirectionalDerivative(fmi2Component comp,
                                                    const fmi2ValueReference vUnknown_ref[],
                                                    size_t nUnknown,
                                                    const fmi2ValueReference vKnown_ref[],
                                                    size_t nKnown, const fmi2Real dvKnown[],
                                                    fmi2Real dvUnknown[]) {
    (void)vUnknown_ref, (void)nUnknown, (void)vKnown_ref, (void)nKnown, (void)dvKnown;
    (void)dvUnknown;
    return unsupported(comp, "fmi2GetDirectionalDerivative",
                       "providesDirectionalDerivative=false");
}

/* ---------------------------------------------------------------- co-simulation */

FMI2_Export fmi2Status fmi2SetRealInputDerivatives(fmi2Component comp,
                                                   const fmi2ValueReference vr[], size_t nvr,
                                                   const fmi2Integer order[],
                                                   const fmi2Real value[]) {
    (void)vr, (void)nvr, (void)order, (void)value;
    return unsupported(comp, "fmi2SetRealInputDerivatives", "canInterpolateInputs=false");
}

FMI2_Export fmi2Status fmi2GetRealOutputDerivatives(fmi2Component comp,
                                                    const fmi2ValueReference vr[], size_t nvr,
                                                    const fmi2Integer order[],
                                                    fmi2Real value[]) {
    (void)vr, (void)nvr, (void)order, (void)value;
    return unsupported(comp, "fmi2GetRealOutputDerivatives", "maxOutputDerivativeOrder=0");
}

FMI2_Export fmi2Status fmi2DoStep(fmi2Component comp, fmi2Real currentCommunicationPoint,
                                  fmi2Real communicationStepSize,
                                  fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    Fmi2Instance *fmu = comp;
    const double t = currentCommunicationPoint, h = communicationStepSize;
    fmi2Status status;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!allowed(fmu, "fmi2DoStep", IN(FMI2_STEP))) return refused(fmu);
    if (!(h > 0.0) || !isfinite(h) || !isfinite(t)) {
        fmi2_log(fmu, fmi2Error, "fmi2DoStep: step size h = %g at t = %g: h must be finite "
                                 "and > 0", h, t);
        return fmi2Error;
    }
    status = fmi2_model.do_step(fmu, t, h);
    if (status == fmi2OK) fmu->life.time = t + h; /* follows the master's communication point */
    return status;
}

FMI2_Export fmi2Status fmi2CancelStep(fmi2Component comp) {
    return unsupported(comp, "fmi2CancelStep", "fmi2DoStep never returns fmi2Pending");
}

FMI2_Export fmi2Status fmi2GetStatus(fmi2Component comp, const fmi2StatusKind s,
                                     fmi2Status *value) {
    (void)s, (void)value;
    return comp == NULL ? fmi2Error : fmi2Discard; /* no asynchronous steps */
}

FMI2_Export fmi2Status fmi2GetRealStatus(fmi2Component comp, const fmi2StatusKind s,
                                         fmi2Real *value) {
    Fmi2Instance *fmu = comp;
    if (!allowed(fmu, "fmi2GetRealStatus", ALIVE)) return refused(fmu);
    if (s != fmi2LastSuccessfulTime || value == NULL) return fmi2Discard;
    *value = fmu->life.time;
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2GetIntegerStatus(fmi2Component comp, const fmi2StatusKind s,
                                            fmi2Integer *value) {
    (void)s, (void)value;
    return comp == NULL ? fmi2Error : fmi2Discard;
}

FMI2_Export fmi2Status fmi2GetBooleanStatus(fmi2Component comp, const fmi2StatusKind s,
                                            fmi2Boolean *value) {
    Fmi2Instance *fmu = comp;
    if (!allowed(fmu, "fmi2GetBooleanStatus", ALIVE)) return refused(fmu);
    if (s != fmi2Terminated || value == NULL) return fmi2Discard;
    *value = fmi2False; /* these FMUs never ask to end the simulation */
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2GetStringStatus(fmi2Component comp, const fmi2StatusKind s,
                                           fmi2String *value) {
    (void)s, (void)value;
    return comp == NULL ? fmi2Error : fmi2Discard;
}
