/* The FMI 2.0 functions of the test units (unit.h includes this file when the unit is not built
 * with -DSKIDSIM_FMI3): every common and co-simulation function, as FMI 2.0 requires whatever
 * the capability flags say, each a thin wrapper of unit.h's state, step and hooks. */

#include "fmi2Functions.h"

typedef struct {
    State s;
    fmi2CallbackFunctions callbacks;
    char name[128];
} Unit;

static void log_error(Unit *u, const char *message) {
    if (u->callbacks.logger != NULL) {
        u->callbacks.logger(u->callbacks.componentEnvironment, u->name, fmi2Error, "error",
                            message);
    }
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n,
                               const fmi2String categories[]) {
    (void)c; (void)on; (void)n; (void)categories;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid,
                              fmi2String resources, const fmi2CallbackFunctions *callbacks,
                              fmi2Boolean visible, fmi2Boolean logging) {
    (void)guid; (void)resources; (void)visible; (void)logging;
    if (type != fmi2CoSimulation) {
        return NULL;
    }
    Unit *u = calloc(1, sizeof(Unit));
    if (u == NULL) {
        return NULL;
    }
    if (callbacks != NULL) {
        u->callbacks = *callbacks;
    }
    snprintf(u->name, sizeof u->name, "%s", name != NULL ? name : "");
    start_state(&u->s);
    return u;
}

void fmi2FreeInstance(fmi2Component c) { free(c); }

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolerance_defined,
                               fmi2Real tolerance, fmi2Real start, fmi2Boolean stop_defined,
                               fmi2Real stop) {
    (void)tolerance_defined; (void)tolerance; (void)stop_defined; (void)stop;
    ((Unit *)c)->s.time = start;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) { (void)c; return fmi2OK; }

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    model_init(&((Unit *)c)->s);
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) { (void)c; return fmi2OK; }

fmi2Status fmi2Reset(fmi2Component c) {
    start_state(&((Unit *)c)->s);
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                       fmi2Real value[]) {
    for (size_t i = 0; i < n; i++) {
        double *v = real_of(&((Unit *)c)->s, vr[i], 0);
        if (v == NULL) {
            log_error(c, "no Real of this value reference");
            return fmi2Error;
        }
        value[i] = *v;
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                       const fmi2Real value[]) {
    for (size_t i = 0; i < n; i++) {
        double *v = real_of(&((Unit *)c)->s, vr[i], 1);
        if (v == NULL) {
            log_error(c, "no settable Real of this value reference");
            return fmi2Error;
        }
        *v = value[i];
    }
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                          fmi2Integer value[]) {
    for (size_t i = 0; i < n; i++) {
        int *v = integer_of(&((Unit *)c)->s, vr[i]);
        if (v == NULL) {
            return fmi2Error;
        }
        value[i] = *v;
    }
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                          const fmi2Integer value[]) {
    for (size_t i = 0; i < n; i++) {
        int *v = integer_of(&((Unit *)c)->s, vr[i]);
        if (v == NULL) {
            return fmi2Error;
        }
        *v = value[i];
    }
    return fmi2OK;
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                          fmi2Boolean value[]) {
    (void)c; (void)vr; (void)value;
    return n == 0 ? fmi2OK : fmi2Error;
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                          const fmi2Boolean value[]) {
    (void)c; (void)vr; (void)value;
    return n == 0 ? fmi2OK : fmi2Error;
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                         fmi2String value[]) {
    for (size_t i = 0; i < n; i++) {
        if (vr[i] != VR_CRASH_MARKER) {
            return fmi2Error;
        }
        value[i] = ((Unit *)c)->s.crash_marker;
    }
    return fmi2OK;
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                         const fmi2String value[]) {
    for (size_t i = 0; i < n; i++) {
        if (!set_string(&((Unit *)c)->s, vr[i], value[i])) {
            return fmi2Error;
        }
    }
    return fmi2OK;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean no_prior) {
    (void)no_prior;
    char message[160];
    if (step_unit(&((Unit *)c)->s, t, h, message, sizeof message)) {
        log_error(c, message);
        return fmi2Error;
    }
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component c) { (void)c; return fmi2Error; }

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                       size_t n, const fmi2Integer order[],
                                       const fmi2Real value[]) {
    (void)c; (void)vr; (void)order; (void)value;
    return n == 0 ? fmi2OK : fmi2Error;
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                        size_t n, const fmi2Integer order[], fmi2Real value[]) {
    (void)c; (void)vr; (void)order; (void)value;
    return n == 0 ? fmi2OK : fmi2Error;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference unknown[],
                                        size_t n_unknown, const fmi2ValueReference known[],
                                        size_t n_known, const fmi2Real dv_known[],
                                        fmi2Real dv_unknown[]) {
    (void)c; (void)unknown; (void)n_unknown; (void)known; (void)n_known; (void)dv_known;
    (void)dv_unknown;
    return fmi2Error;
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind kind, fmi2Status *value) {
    (void)c; (void)kind; (void)value;
    return fmi2Discard;
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind kind, fmi2Real *value) {
    (void)c; (void)kind; (void)value;
    return fmi2Discard;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind kind,
                                fmi2Integer *value) {
    (void)c; (void)kind; (void)value;
    return fmi2Discard;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind kind,
                                fmi2Boolean *value) {
    (void)c; (void)kind; (void)value;
    return fmi2Discard;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind kind, fmi2String *value) {
    (void)c; (void)kind; (void)value;
    return fmi2Discard;
}

/* The state: unit.h's copy of the struct, or an error without state support. */
static fmi2Status no_state(fmi2Component c) {
    log_error(c, "this unit cannot get, set or serialize its state");
    return fmi2Error;
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *state) {
    if (!STATE_SUPPORT) {
        return no_state(c);
    }
    return copy_state(state, &((Unit *)c)->s) ? fmi2OK : fmi2Error;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate state) {
    if (!STATE_SUPPORT) {
        return no_state(c);
    }
    ((Unit *)c)->s = *(const State *)state;
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *state) {
    (void)c;
    free(*state);
    *state = NULL;
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate state, size_t *size) {
    (void)state;
    if (!STATE_SUPPORT) {
        return no_state(c);
    }
    *size = sizeof(State);
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate state, fmi2Byte bytes[],
                                 size_t size) {
    if (!STATE_SUPPORT) {
        return no_state(c);
    }
    if (size != sizeof(State)) {
        return fmi2Error;
    }
    memcpy(bytes, state, sizeof(State));
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte bytes[], size_t size,
                                   fmi2FMUstate *state) {
    if (!STATE_SUPPORT) {
        return no_state(c);
    }
    /* At least the struct: a host may pass its buffer with a terminator after the bytes. */
    if (size < sizeof(State)) {
        log_error(c, "a serialized state too small to be this unit's");
        return fmi2Error;
    }
    return copy_state(state, bytes) ? fmi2OK : fmi2Error;
}
