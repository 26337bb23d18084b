/* The FMI 2.0 co-simulation skeleton shared by ServoXY, Faulty and BoltPolicy.
 *
 * fmi2_skeleton.c implements every fmi2* function: instantiation, the life cycle and which
 * call each mode allows, logging, the get/set guards, FMU states (a copy of the model's
 * state, optionally serialised) and the refusal of what these FMUs do not support. A model
 * file supplies the model only: it defines `fmi2_model` (below), its variable table, the
 * size of its state struct and a few hooks, and writes nothing FMI-specific beyond them.
 * Each FMU's sources/ carries a copy of both skeleton files (fmus/build.py), so each FMU
 * still rebuilds on its own.
 *
 * What the skeleton guarantees, for every model:
 * - Modes: Instantiated -> InitializationMode -> StepMode -> Terminated, plus Error and Fatal,
 *   which only a do_step hook enters. A call the current mode does not allow returns
 *   fmi2Error (fmi2Fatal in the Fatal state, where only fmi2FreeInstance is allowed) and
 *   logs why. The Error state allows fmi2Get*, fmi2SetFMUstate, fmi2FreeFMUstate, fmi2Reset
 *   and fmi2FreeInstance.
 * - Variables: Reals with value references 0 .. n_reals - 1 and, optionally, Integer
 *   parameters 0 .. n_integers - 1 (set before fmi2ExitInitializationMode); no Booleans or
 *   Strings. A rejected fmi2Set* call changes nothing.
 * - Time: fmi2SetupExperiment sets it; a do_step hook that returns fmi2OK advances it to
 *   t + h (it follows the master's communication points); any other status leaves it.
 * - An FMU state is the mode, the time and a copy of the model's state struct, so the model
 *   state must be plain data (no pointers). Restoring one taken before an fmi2Error makes
 *   the instance usable again.
 * - Error messages are always logged; fmi2OK messages only with loggingOn (logEvents). The
 *   logger gets the formatted text, with '%' doubled, so importers that do not expand
 *   printf arguments still receive the full text.
 * - No global state: any number of instances can live in one process.
 */
#ifndef FMI2_SKELETON_H
#define FMI2_SKELETON_H

#include <stddef.h>
#include <stdint.h>

#include "fmi2Functions.h"

typedef enum {
    FMI2_INSTANTIATED = 0,
    FMI2_INIT = 1, /* initialization mode */
    FMI2_STEP = 2,
    FMI2_TERMINATED = 3,
    FMI2_ERROR = 4, /* only a do_step hook enters it (Faulty's injected fmi2Error) */
    FMI2_FATAL = 5, /* likewise (Faulty's injected fmi2Fatal) */
    FMI2_N_MODES = 6
} Fmi2Mode;

/* Causality of a Real variable; parameters have variability fixed. */
typedef enum { FMI2_PARAMETER, FMI2_INPUT, FMI2_OUTPUT } Fmi2Causality;

/* The part of an FMU state the skeleton keeps. */
typedef struct {
    int mode;      /* an Fmi2Mode */
    fmi2Real time; /* communication point reached by the last successful fmi2DoStep */
} Fmi2LifeCycle;

typedef struct {
    Fmi2LifeCycle life;
    void *state; /* the model's state struct, fmi2_model.state_size bytes */
    fmi2CallbackFunctions cb; /* copied: the caller's struct need not outlive the call */
    char *name;
    int log_events;
} Fmi2Instance;

/* What a model file supplies. The hooks run only where the skeleton has checked the mode
 * and the value references; a hook that refuses logs why with fmi2_log. */
typedef struct {
    const char *identifier; /* modelIdentifier, as in the messages */
    const char *guid;       /* must match modelDescription.xml */
    const char *const *log_categories; /* those of modelDescription.xml, NULL-terminated */

    unsigned n_reals;
    const char *const *real_names;       /* indexed by value reference */
    const Fmi2Causality *real_causality; /* indexed by value reference */
    unsigned n_integers; /* Integer parameters; 0: none */

    size_t state_size; /* sizeof the model's state struct */
    /* Serialised FMU states open with this tag (up to 8 characters) and version; NULL:
     * canSerializeFMUstate="false". Change the version whenever the state layout changes. */
    const char *state_tag;
    uint32_t state_version;

    /* The state at instantiation and fmi2Reset (the skeleton resets mode and time). */
    void (*reset)(void *state);
    /* Checks the parameters and applies them; fmi2OK enters StepMode. */
    fmi2Status (*exit_initialization)(Fmi2Instance *fmu);
    /* One communication step from t (finite) by h (finite, > 0). */
    fmi2Status (*do_step)(Fmi2Instance *fmu, fmi2Real t, fmi2Real h);
    fmi2Real (*get_real)(const Fmi2Instance *fmu, fmi2ValueReference vr);
    void (*set_real)(Fmi2Instance *fmu, fmi2ValueReference vr, fmi2Real value);
    fmi2Integer (*get_integer)(const Fmi2Instance *fmu, fmi2ValueReference vr); /* or NULL */
    void (*set_integer)(Fmi2Instance *fmu, fmi2ValueReference vr, fmi2Integer value);
} Fmi2Model;

/* Defined by the model file. */
extern const Fmi2Model fmi2_model;

/* Logs a printf-style message: always for a status other than fmi2OK, for fmi2OK only with
 * logging on. The category follows the status (logEvents, logStatusError, ...). */
void fmi2_log(const Fmi2Instance *fmu, fmi2Status status, const char *fmt, ...);

#endif
