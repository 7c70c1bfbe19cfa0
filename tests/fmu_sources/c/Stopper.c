/*
 * Stopper: a minimal FMI 2.0 co-simulation FMU for the exocosim test suite.
 *
 * It keeps its own clock y and steps it like any slave until t_stop. A step that
 * would pass t_stop (with a tolerance of 1e-9*max(1,|t_stop|)):
 *   - terminate = true:  advances only to t_stop and returns fmi2Discard with
 *                        fmi2Terminated = true, fmi2LastSuccessfulTime = t_stop
 *                        (the slave asks the master to end the simulation);
 *   - terminate = false: does not step at all and returns fmi2Discard with
 *                        fmi2Terminated = false, fmi2LastSuccessfulTime = t
 *                        (a failure to step, not a terminate request).
 * After a discard the instance is in the state "step failed": fmi2DoStep returns
 * fmi2Error, the getters, the status functions, fmi2Terminate, fmi2Reset and
 * fmi2FreeInstance remain available.
 *
 * Written after the pattern of the Modelica Reference-FMUs (state masks checked in
 * every function, messages through the logger callback with the instance name), but
 * self-contained: it needs only the FMI 2.0 headers (fmi2Functions.h and the two
 * headers it includes). Compiled into a shared library the functions carry no
 * prefix; an importer compiling it as a source FMU may define FMI2_FUNCTION_PREFIX
 * (to "Stopper_") when it compiles this file with the standard headers (fmpy's copy
 * of fmi2Functions.h ignores the macro and never prefixes).
 *
 * FMU state, directional derivatives, input/output derivatives and asynchronous
 * stepping are not supported: those functions log an error and return fmi2Error.
 *
 * An fmi2Error caused by an illegal call or an invalid argument leaves the instance
 * in the state it was in (lenient, so that a master can still terminate and free it).
 */

#include <math.h>
#include <stdarg.h>
#include <stdbool.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

/* Must match the guid attribute of modelDescription.xml; build_c_fmus.py reads it from here. */
#define STOPPER_GUID "{8c4e0bd2-5a61-4f3e-9d27-3b1f6e0a9c55}"

#define LABEL "stopper"

/* Start values (the same as in modelDescription.xml). */
#define T_STOP_START    0.5
#define TERMINATE_START true
#define U_START         0.0
#define U_SEEN_START    0.0
#define N_STEPS_START   0

/* Value references */
enum {
    VR_T_STOP    = 0,   /* Real    parameter, fixed   */
    VR_TERMINATE = 1,   /* Boolean parameter, fixed   */
    VR_U         = 2,   /* Real    input              */
    VR_Y         = 3,   /* Real    output, calculated */
    VR_U_SEEN    = 4,   /* Real    output             */
    VR_N_STEPS   = 5,   /* Integer output             */
    VR_LABEL     = 6    /* String  output             */
};

/* States of the FMI 2.0 co-simulation state machine (bit masks). */
typedef enum {
    Instantiated       = 1 << 0,
    InitializationMode = 1 << 1,
    StepComplete       = 1 << 2,
    StepInProgress     = 1 << 3,   /* never entered: fmi2DoStep never returns fmi2Pending */
    StepFailed         = 1 << 4,   /* after fmi2DoStep returned fmi2Discard */
    Terminated         = 1 << 5
} State;

#define ANY_STATE (Instantiated | InitializationMode | StepComplete | StepInProgress | StepFailed | Terminated)

/* Which states each function may be called in (FMI 2.0 section 4.2.4). */
#define MASK_SetDebugLogging         ANY_STATE
#define MASK_SetupExperiment         Instantiated
#define MASK_EnterInitializationMode Instantiated
#define MASK_ExitInitializationMode  InitializationMode
#define MASK_Terminate               (StepComplete | StepFailed)
#define MASK_Reset                   ANY_STATE
#define MASK_Get                     (InitializationMode | StepComplete | StepFailed | Terminated)
#define MASK_SetReal                 (Instantiated | InitializationMode | StepComplete)
#define MASK_SetOther                (Instantiated | InitializationMode | StepComplete)
#define MASK_SetParameter            (Instantiated | InitializationMode)   /* fixed parameters */
#define MASK_FMUstate                ANY_STATE
#define MASK_DirectionalDerivative   (InitializationMode | StepComplete | StepFailed | Terminated)
#define MASK_SetRealInputDerivatives (Instantiated | InitializationMode | StepComplete)
#define MASK_GetRealOutputDerivatives (StepComplete | StepFailed | Terminated)
#define MASK_DoStep                  StepComplete
#define MASK_CancelStep              StepInProgress
#define MASK_Status                  (StepComplete | StepInProgress | StepFailed | Terminated)

/* Log categories (modelDescription.xml <LogCategories>). */
#define LOG_EVENTS  (1u << 0)
#define LOG_DISCARD (1u << 1)
#define LOG_ERROR   (1u << 2)
#define LOG_ALL     (LOG_EVENTS | LOG_DISCARD | LOG_ERROR)

typedef struct {
    char *instanceName;
    fmi2CallbackLogger logger;
    fmi2ComponentEnvironment componentEnvironment;
    unsigned logMask;

    State state;
    double startTime;
    double time;          /* the FMU's clock: y and fmi2LastSuccessfulTime */
    bool terminated;      /* fmi2Terminated: the FMU asked to end the simulation */

    double t_stop;
    bool terminate;
    double u;
    double u_seen;
    int n_steps;
} Stopper;

static const char *stateName(State s) {
    switch (s) {
    case Instantiated:       return "Instantiated";
    case InitializationMode: return "Initialization Mode";
    case StepComplete:       return "Step Complete";
    case StepInProgress:     return "Step In Progress";
    case StepFailed:         return "Step Failed";
    case Terminated:         return "Terminated";
    }
    return "?";
}

/* ------------------------------------------------------------------------------------------ */
/* Logging                                                                                    */
/* ------------------------------------------------------------------------------------------ */

static unsigned categoryBit(const char *category) {
    if (strcmp(category, "logEvents") == 0)        return LOG_EVENTS;
    if (strcmp(category, "logStatusDiscard") == 0) return LOG_DISCARD;
    if (strcmp(category, "logStatusError") == 0)   return LOG_ERROR;
    if (strcmp(category, "logAll") == 0)           return LOG_ALL;
    return 0;
}

/* Format the message here and hand it on with any '%' doubled: the logger callback is
   variadic and treats its message argument as a format string. */
static void logMessage(Stopper *S, fmi2Status status, const char *category, const char *fmt, va_list args) {
    if (!S->logger || !(S->logMask & categoryBit(category))) return;

    char text[1024];
    vsnprintf(text, sizeof(text), fmt, args);

    char escaped[2 * sizeof(text)];
    size_t j = 0;
    for (size_t i = 0; text[i] != '\0' && j + 2 < sizeof(escaped); i++) {
        if (text[i] == '%') escaped[j++] = '%';
        escaped[j++] = text[i];
    }
    escaped[j] = '\0';

    S->logger(S->componentEnvironment, S->instanceName, status, category, escaped);
}

#if defined(__GNUC__)
#define PRINTF_LIKE __attribute__((format(printf, 2, 3)))
#else
#define PRINTF_LIKE
#endif

static void logEvent(Stopper *S, const char *fmt, ...) PRINTF_LIKE;
static void logDiscard(Stopper *S, const char *fmt, ...) PRINTF_LIKE;
static void logError(Stopper *S, const char *fmt, ...) PRINTF_LIKE;

static void logEvent(Stopper *S, const char *fmt, ...) {
    va_list args;
    va_start(args, fmt);
    logMessage(S, fmi2OK, "logEvents", fmt, args);
    va_end(args);
}

static void logDiscard(Stopper *S, const char *fmt, ...) {
    va_list args;
    va_start(args, fmt);
    logMessage(S, fmi2Discard, "logStatusDiscard", fmt, args);
    va_end(args);
}

static void logError(Stopper *S, const char *fmt, ...) {
    va_list args;
    va_start(args, fmt);
    logMessage(S, fmi2Error, "logStatusError", fmt, args);
    va_end(args);
}

/* ------------------------------------------------------------------------------------------ */
/* Helpers                                                                                    */
/* ------------------------------------------------------------------------------------------ */

/* The instance pointer and the state: every function taking an fmi2Component starts with this. */
#define BEGIN(name, mask)                                                               \
    Stopper *S = (Stopper *)c;                                                          \
    if (!S) return fmi2Error;                                                           \
    if (!(S->state & (mask))) {                                                         \
        logError(S, "%s: illegal call sequence (not allowed in %s).", name,             \
                 stateName(S->state));                                                  \
        return fmi2Error;                                                               \
    }

#define NOT_NULL(name, p)                                                               \
    do {                                                                                \
        if (!(p)) {                                                                     \
            logError(S, "%s: argument %s must not be NULL.", name, #p);                 \
            return fmi2Error;                                                           \
        }                                                                               \
    } while (0)

#define ARRAYS_NOT_NULL(name)                                                           \
    do {                                                                                \
        if (nvr > 0) {                                                                  \
            NOT_NULL(name, vr);                                                         \
            NOT_NULL(name, value);                                                      \
        }                                                                               \
    } while (0)

static double tolerance(double t) {
    return 1e-9 * fmax(1.0, fabs(t));
}

static void setStartValues(Stopper *S) {
    S->startTime  = 0.0;
    S->time       = 0.0;
    S->terminated = false;
    S->t_stop     = T_STOP_START;
    S->terminate  = TERMINATE_START;
    S->u          = U_START;
    S->u_seen     = U_SEEN_START;
    S->n_steps    = N_STEPS_START;
}

static fmi2Status unsupported(Stopper *S, const char *name, const char *why) {
    logError(S, "%s is not supported (%s).", name, why);
    return fmi2Error;
}

static fmi2Status unknownVr(Stopper *S, const char *name, fmi2ValueReference vr) {
    logError(S, "%s: no variable of this type has value reference %u.", name, (unsigned)vr);
    return fmi2Error;
}

/* ------------------------------------------------------------------------------------------ */
/* Inquire platform and version, logging                                                      */
/* ------------------------------------------------------------------------------------------ */

const char *fmi2GetTypesPlatform(void) {
    return fmi2TypesPlatform;
}

const char *fmi2GetVersion(void) {
    return fmi2Version;
}

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    BEGIN("fmi2SetDebugLogging", MASK_SetDebugLogging)

    unsigned bits = 0;
    if (nCategories == 0) {
        bits = LOG_ALL;
    } else {
        NOT_NULL("fmi2SetDebugLogging", categories);
        for (size_t i = 0; i < nCategories; i++) {
            const unsigned bit = categories[i] ? categoryBit(categories[i]) : 0;
            if (!bit) {
                logError(S, "fmi2SetDebugLogging: unknown log category \"%s\" (expected logEvents, "
                         "logStatusDiscard, logStatusError or logAll).",
                         categories[i] ? categories[i] : "(NULL)");
                return fmi2Error;
            }
            bits |= bit;
        }
    }
    if (loggingOn) S->logMask |= bits;
    else S->logMask &= ~bits;
    return fmi2OK;
}

/* ------------------------------------------------------------------------------------------ */
/* Creation and destruction                                                                   */
/* ------------------------------------------------------------------------------------------ */

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    (void)fmuResourceLocation;   /* no resources */
    (void)visible;

    if (!functions || !functions->logger) return NULL;   /* nobody to tell why */

    /* A stack instance to log through until the real one exists. */
    Stopper tmp;
    memset(&tmp, 0, sizeof(tmp));
    tmp.instanceName = (char *)(instanceName ? instanceName : "Stopper");
    tmp.logger = functions->logger;
    tmp.componentEnvironment = functions->componentEnvironment;
    tmp.logMask = LOG_ALL;

    if (!instanceName || instanceName[0] == '\0') {
        logError(&tmp, "fmi2Instantiate: instanceName must be a non-empty string.");
        return NULL;
    }
    if (fmuType != fmi2CoSimulation) {
        logError(&tmp, "fmi2Instantiate: Stopper supports co-simulation only (fmuType = %d).", (int)fmuType);
        return NULL;
    }
    if (!fmuGUID || strcmp(fmuGUID, STOPPER_GUID) != 0) {
        logError(&tmp, "fmi2Instantiate: wrong GUID %s, expected %s.", fmuGUID ? fmuGUID : "(NULL)",
                 STOPPER_GUID);
        return NULL;
    }

    /* canNotUseMemoryManagementFunctions = true: the FMU allocates on its own. */
    Stopper *S = (Stopper *)calloc(1, sizeof(Stopper));
    char *name = (char *)malloc(strlen(instanceName) + 1);
    if (!S || !name) {
        free(S);
        free(name);
        logError(&tmp, "fmi2Instantiate: out of memory.");
        return NULL;
    }
    strcpy(name, instanceName);

    S->instanceName = name;
    S->logger = functions->logger;
    S->componentEnvironment = functions->componentEnvironment;
    /* Errors and discards are always reported; debug messages only with loggingOn. */
    S->logMask = LOG_ERROR | LOG_DISCARD | (loggingOn ? LOG_EVENTS : 0u);
    S->state = Instantiated;
    setStartValues(S);

    logEvent(S, "fmi2Instantiate: instantiated.");
    return (fmi2Component)S;
}

void fmi2FreeInstance(fmi2Component c) {
    Stopper *S = (Stopper *)c;
    if (!S) return;
    free(S->instanceName);
    free(S);
}

/* ------------------------------------------------------------------------------------------ */
/* Initialization, termination, reset                                                         */
/* ------------------------------------------------------------------------------------------ */

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance_,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    (void)toleranceDefined;
    (void)tolerance_;
    (void)stopTimeDefined;   /* the experiment's stop time does not matter to Stopper */
    (void)stopTime;
    BEGIN("fmi2SetupExperiment", MASK_SetupExperiment)

    if (!isfinite(startTime)) {
        logError(S, "fmi2SetupExperiment: startTime must be finite.");
        return fmi2Error;
    }
    S->startTime = startTime;
    S->time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    BEGIN("fmi2EnterInitializationMode", MASK_EnterInitializationMode)
    S->time = S->startTime;
    S->state = InitializationMode;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    BEGIN("fmi2ExitInitializationMode", MASK_ExitInitializationMode)
    S->state = StepComplete;
    logEvent(S, "fmi2ExitInitializationMode: t = %.17g, t_stop = %.17g, terminate = %s.", S->time, S->t_stop,
             S->terminate ? "true" : "false");
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) {
    BEGIN("fmi2Terminate", MASK_Terminate)
    S->state = Terminated;
    logEvent(S, "fmi2Terminate: terminated at t = %.17g after %d steps.", S->time, S->n_steps);
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c) {
    BEGIN("fmi2Reset", MASK_Reset)
    setStartValues(S);
    S->state = Instantiated;
    return fmi2OK;
}

/* ------------------------------------------------------------------------------------------ */
/* Getting and setting variable values                                                        */
/* ------------------------------------------------------------------------------------------ */

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    BEGIN("fmi2GetReal", MASK_Get)
    ARRAYS_NOT_NULL("fmi2GetReal");
    for (size_t i = 0; i < nvr; i++) {
        switch (vr[i]) {
        case VR_T_STOP: value[i] = S->t_stop; break;
        case VR_U:      value[i] = S->u; break;
        case VR_Y:      value[i] = S->time; break;
        case VR_U_SEEN: value[i] = S->u_seen; break;
        default:        return unknownVr(S, "fmi2GetReal", vr[i]);
        }
    }
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    BEGIN("fmi2GetInteger", MASK_Get)
    ARRAYS_NOT_NULL("fmi2GetInteger");
    for (size_t i = 0; i < nvr; i++) {
        switch (vr[i]) {
        case VR_N_STEPS: value[i] = S->n_steps; break;
        default:         return unknownVr(S, "fmi2GetInteger", vr[i]);
        }
    }
    return fmi2OK;
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    BEGIN("fmi2GetBoolean", MASK_Get)
    ARRAYS_NOT_NULL("fmi2GetBoolean");
    for (size_t i = 0; i < nvr; i++) {
        switch (vr[i]) {
        case VR_TERMINATE: value[i] = S->terminate ? fmi2True : fmi2False; break;
        default:           return unknownVr(S, "fmi2GetBoolean", vr[i]);
        }
    }
    return fmi2OK;
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    BEGIN("fmi2GetString", MASK_Get)
    ARRAYS_NOT_NULL("fmi2GetString");
    for (size_t i = 0; i < nvr; i++) {
        switch (vr[i]) {
        case VR_LABEL: value[i] = LABEL; break;
        default:       return unknownVr(S, "fmi2GetString", vr[i]);
        }
    }
    return fmi2OK;
}

static fmi2Status settableParameter(Stopper *S, const char *fname, const char *var) {
    if (!(S->state & MASK_SetParameter)) {
        logError(S, "%s: the fixed parameter %s can only be set before fmi2ExitInitializationMode.", fname, var);
        return fmi2Error;
    }
    return fmi2OK;
}

static fmi2Status notSettable(Stopper *S, const char *fname, const char *var) {
    logError(S, "%s: %s is an output and cannot be set.", fname, var);
    return fmi2Error;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    BEGIN("fmi2SetReal", MASK_SetReal)
    ARRAYS_NOT_NULL("fmi2SetReal");
    /* Check everything first so that a failing call changes nothing. */
    for (size_t i = 0; i < nvr; i++) {
        switch (vr[i]) {
        case VR_T_STOP:
            if (settableParameter(S, "fmi2SetReal", "t_stop") != fmi2OK) return fmi2Error;
            if (!isfinite(value[i])) {
                logError(S, "fmi2SetReal: t_stop must be finite.");
                return fmi2Error;
            }
            break;
        case VR_U:      break;
        case VR_Y:      return notSettable(S, "fmi2SetReal", "y");
        case VR_U_SEEN: return notSettable(S, "fmi2SetReal", "u_seen");
        default:        return unknownVr(S, "fmi2SetReal", vr[i]);
        }
    }
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] == VR_T_STOP) S->t_stop = value[i];
        else S->u = value[i];
    }
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]) {
    (void)value;   /* no settable variable of this type */
    BEGIN("fmi2SetInteger", MASK_SetOther)
    ARRAYS_NOT_NULL("fmi2SetInteger");
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] == VR_N_STEPS) return notSettable(S, "fmi2SetInteger", "n_steps");
        return unknownVr(S, "fmi2SetInteger", vr[i]);
    }
    return fmi2OK;
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[]) {
    BEGIN("fmi2SetBoolean", MASK_SetOther)
    ARRAYS_NOT_NULL("fmi2SetBoolean");
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] != VR_TERMINATE) return unknownVr(S, "fmi2SetBoolean", vr[i]);
        if (settableParameter(S, "fmi2SetBoolean", "terminate") != fmi2OK) return fmi2Error;
    }
    for (size_t i = 0; i < nvr; i++) S->terminate = value[i] != fmi2False;
    return fmi2OK;
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    (void)value;   /* no settable variable of this type */
    BEGIN("fmi2SetString", MASK_SetOther)
    ARRAYS_NOT_NULL("fmi2SetString");
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] == VR_LABEL) return notSettable(S, "fmi2SetString", "label");
        return unknownVr(S, "fmi2SetString", vr[i]);
    }
    return fmi2OK;
}

/* ------------------------------------------------------------------------------------------ */
/* FMU state and partial derivatives: not supported                                           */
/* ------------------------------------------------------------------------------------------ */

#define NO_FMU_STATE "canGetAndSetFMUstate and canSerializeFMUstate are false"

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    (void)FMUstate;
    BEGIN("fmi2GetFMUstate", MASK_FMUstate)
    return unsupported(S, "fmi2GetFMUstate", NO_FMU_STATE);
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    (void)FMUstate;
    BEGIN("fmi2SetFMUstate", MASK_FMUstate)
    return unsupported(S, "fmi2SetFMUstate", NO_FMU_STATE);
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    (void)FMUstate;
    BEGIN("fmi2FreeFMUstate", MASK_FMUstate)
    return unsupported(S, "fmi2FreeFMUstate", NO_FMU_STATE);
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    (void)FMUstate;
    (void)size;
    BEGIN("fmi2SerializedFMUstateSize", MASK_FMUstate)
    return unsupported(S, "fmi2SerializedFMUstateSize", NO_FMU_STATE);
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size) {
    (void)FMUstate;
    (void)serializedState;
    (void)size;
    BEGIN("fmi2SerializeFMUstate", MASK_FMUstate)
    return unsupported(S, "fmi2SerializeFMUstate", NO_FMU_STATE);
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate) {
    (void)serializedState;
    (void)size;
    (void)FMUstate;
    BEGIN("fmi2DeSerializeFMUstate", MASK_FMUstate)
    return unsupported(S, "fmi2DeSerializeFMUstate", NO_FMU_STATE);
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
    (void)vUnknown_ref;
    (void)nUnknown;
    (void)vKnown_ref;
    (void)nKnown;
    (void)dvKnown;
    (void)dvUnknown;
    BEGIN("fmi2GetDirectionalDerivative", MASK_DirectionalDerivative)
    return unsupported(S, "fmi2GetDirectionalDerivative", "providesDirectionalDerivative is false");
}

/* ------------------------------------------------------------------------------------------ */
/* Co-simulation: simulating the slave                                                        */
/* ------------------------------------------------------------------------------------------ */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    (void)vr;
    (void)nvr;
    (void)order;
    (void)value;
    BEGIN("fmi2SetRealInputDerivatives", MASK_SetRealInputDerivatives)
    return unsupported(S, "fmi2SetRealInputDerivatives", "canInterpolateInputs is false");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    (void)vr;
    (void)nvr;
    (void)order;
    (void)value;
    BEGIN("fmi2GetRealOutputDerivatives", MASK_GetRealOutputDerivatives)
    return unsupported(S, "fmi2GetRealOutputDerivatives", "maxOutputDerivativeOrder is 0");
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    (void)noSetFMUStatePriorToCurrentPoint;
    BEGIN("fmi2DoStep", MASK_DoStep)

    const double t = currentCommunicationPoint, h = communicationStepSize;

    if (!isfinite(t) || fabs(t - S->time) > tolerance(S->time)) {
        logError(S, "fmi2DoStep: currentCommunicationPoint = %.17g but the FMU is at t = %.17g.", t, S->time);
        return fmi2Error;
    }
    if (!(h > 0.0) || !isfinite(h)) {
        logError(S, "fmi2DoStep: communicationStepSize must be > 0 and finite but was %.17g.", h);
        return fmi2Error;
    }

    const double tol = tolerance(S->t_stop);
    const double next = t + h;

    if (next > S->t_stop + tol) {
        /* The step would pass t_stop. */
        S->state = StepFailed;
        if (S->terminate) {
            if (S->t_stop - S->time > tol) {   /* a partial step up to t_stop */
                S->u_seen = S->u;
                S->n_steps++;
            }
            S->time = S->t_stop;
            S->terminated = true;
            logDiscard(S, "fmi2DoStep: the step from t = %.17g by h = %.17g passes t_stop = %.17g; "
                       "stopped at t_stop and asking to terminate the simulation (fmi2Terminated = true).",
                       t, h, S->t_stop);
        } else {
            S->terminated = false;
            logDiscard(S, "fmi2DoStep: the step from t = %.17g by h = %.17g passes t_stop = %.17g; "
                       "not stepped (fmi2Terminated = false, fmi2LastSuccessfulTime = %.17g).",
                       t, h, S->t_stop, S->time);
        }
        return fmi2Discard;
    }

    /* A normal step; one landing within the tolerance of t_stop lands on t_stop. */
    S->u_seen = S->u;
    S->time = fabs(next - S->t_stop) <= tol ? S->t_stop : next;
    S->n_steps++;
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    BEGIN("fmi2CancelStep", MASK_CancelStep)
    /* Unreachable: the state is never Step In Progress. */
    return unsupported(S, "fmi2CancelStep", "fmi2DoStep never returns fmi2Pending");
}

/* ------------------------------------------------------------------------------------------ */
/* Co-simulation: status                                                                      */
/* ------------------------------------------------------------------------------------------ */

/* The answer for a status kind this function cannot give (FMI 2.0: fmi2Discard). */
static fmi2Status statusUnavailable(Stopper *S, const char *fname, fmi2StatusKind s) {
    switch (s) {
    case fmi2DoStepStatus:
    case fmi2PendingStatus:
        logDiscard(S, "%s: status kind %d is only available while fmi2DoStep is pending, "
                   "and Stopper's fmi2DoStep never returns fmi2Pending.", fname, (int)s);
        break;
    case fmi2LastSuccessfulTime:
        logDiscard(S, "%s: fmi2LastSuccessfulTime is a Real status (fmi2GetRealStatus).", fname);
        break;
    case fmi2Terminated:
        logDiscard(S, "%s: fmi2Terminated is a Boolean status (fmi2GetBooleanStatus).", fname);
        break;
    default:
        logDiscard(S, "%s: unknown status kind %d.", fname, (int)s);
        break;
    }
    return fmi2Discard;
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    BEGIN("fmi2GetStatus", MASK_Status)
    NOT_NULL("fmi2GetStatus", value);
    return statusUnavailable(S, "fmi2GetStatus", s);
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    BEGIN("fmi2GetRealStatus", MASK_Status)
    NOT_NULL("fmi2GetRealStatus", value);
    if (s == fmi2LastSuccessfulTime) {
        *value = S->time;   /* the end of the last successful step (or the start time) */
        return fmi2OK;
    }
    return statusUnavailable(S, "fmi2GetRealStatus", s);
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    BEGIN("fmi2GetIntegerStatus", MASK_Status)
    NOT_NULL("fmi2GetIntegerStatus", value);
    return statusUnavailable(S, "fmi2GetIntegerStatus", s);
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    BEGIN("fmi2GetBooleanStatus", MASK_Status)
    NOT_NULL("fmi2GetBooleanStatus", value);
    if (s == fmi2Terminated) {
        *value = S->terminated ? fmi2True : fmi2False;
        return fmi2OK;
    }
    return statusUnavailable(S, "fmi2GetBooleanStatus", s);
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    BEGIN("fmi2GetStringStatus", MASK_Status)
    NOT_NULL("fmi2GetStringStatus", value);
    return statusUnavailable(S, "fmi2GetStringStatus", s);
}
