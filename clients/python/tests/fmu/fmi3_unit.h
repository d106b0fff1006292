/* The FMI 3.0 functions of the test units (unit.h includes this file when the unit is built
 * with -DSKIDSIM_FMI3): the common and co-simulation functions as thin wrappers of unit.h's
 * state, step and hooks, and every other function of the FMI 3.0 API (model exchange,
 * scheduled execution, clocks, the other types), which this unit does not support, failing:
 * FMPy loads every one of them from the binary before it instantiates the unit. */

#include "fmi3Functions.h"

typedef struct {
    State s;
    fmi3InstanceEnvironment environment;
    fmi3LogMessageCallback log;
} Unit;

static void log_error(Unit *u, const char *message) {
    if (u->log != NULL) {
        u->log(u->environment, fmi3Error, "error", message);
    }
}

/* What a function of the API that this unit does not support returns. */
static fmi3Status unsupported(fmi3Instance c, const char *function) {
    char message[160];
    snprintf(message, sizeof message, "%s: not supported by this unit", function);
    log_error(c, message);
    return fmi3Error;
}

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance c, fmi3Boolean on, size_t n,
                               const fmi3String categories[]) {
    (void)c; (void)on; (void)n; (void)categories;
    return fmi3OK;
}

fmi3Instance fmi3InstantiateCoSimulation(
    fmi3String name, fmi3String token, fmi3String resources, fmi3Boolean visible,
    fmi3Boolean logging, fmi3Boolean event_mode_used, fmi3Boolean early_return_allowed,
    const fmi3ValueReference required_intermediate[], size_t n_required_intermediate,
    fmi3InstanceEnvironment environment, fmi3LogMessageCallback log,
    fmi3IntermediateUpdateCallback intermediate_update) {
    (void)name; (void)token; (void)resources; (void)visible; (void)logging;
    (void)early_return_allowed; (void)required_intermediate; (void)intermediate_update;
    /* Neither event mode nor intermediate variables: a plain fixed-step unit. */
    if (event_mode_used || n_required_intermediate > 0) {
        return NULL;
    }
    Unit *u = calloc(1, sizeof(Unit));
    if (u == NULL) {
        return NULL;
    }
    u->environment = environment;
    u->log = log;
    start_state(&u->s);
    return u;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String name, fmi3String token,
                                          fmi3String resources, fmi3Boolean visible,
                                          fmi3Boolean logging,
                                          fmi3InstanceEnvironment environment,
                                          fmi3LogMessageCallback log) {
    (void)name; (void)token; (void)resources; (void)visible; (void)logging;
    (void)environment; (void)log;
    return NULL;
}

fmi3Instance fmi3InstantiateScheduledExecution(
    fmi3String name, fmi3String token, fmi3String resources, fmi3Boolean visible,
    fmi3Boolean logging, fmi3InstanceEnvironment environment, fmi3LogMessageCallback log,
    fmi3ClockUpdateCallback clock_update, fmi3LockPreemptionCallback lock,
    fmi3UnlockPreemptionCallback unlock) {
    (void)name; (void)token; (void)resources; (void)visible; (void)logging;
    (void)environment; (void)log; (void)clock_update; (void)lock; (void)unlock;
    return NULL;
}

void fmi3FreeInstance(fmi3Instance c) { free(c); }

fmi3Status fmi3EnterInitializationMode(fmi3Instance c, fmi3Boolean tolerance_defined,
                                       fmi3Float64 tolerance, fmi3Float64 start,
                                       fmi3Boolean stop_defined, fmi3Float64 stop) {
    (void)tolerance_defined; (void)tolerance; (void)stop_defined; (void)stop;
    ((Unit *)c)->s.time = start;
    return fmi3OK;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance c) {
    model_init(&((Unit *)c)->s);
    return fmi3OK;
}

fmi3Status fmi3Terminate(fmi3Instance c) { (void)c; return fmi3OK; }

fmi3Status fmi3Reset(fmi3Instance c) {
    start_state(&((Unit *)c)->s);
    return fmi3OK;
}

/* One Float64 (or Int32) per value reference: these are scalars. */
static int scalars(fmi3Instance c, size_t n_vr, size_t n_values) {
    if (n_vr != n_values) {
        log_error(c, "as many values as value references: these variables are scalars");
        return 0;
    }
    return 1;
}

fmi3Status fmi3GetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t n_vr,
                          fmi3Float64 values[], size_t n_values) {
    if (!scalars(c, n_vr, n_values)) {
        return fmi3Error;
    }
    for (size_t i = 0; i < n_vr; i++) {
        double *v = real_of(&((Unit *)c)->s, vr[i], 0);
        if (v == NULL) {
            log_error(c, "no Float64 of this value reference");
            return fmi3Error;
        }
        values[i] = *v;
    }
    return fmi3OK;
}

fmi3Status fmi3SetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t n_vr,
                          const fmi3Float64 values[], size_t n_values) {
    if (!scalars(c, n_vr, n_values)) {
        return fmi3Error;
    }
    for (size_t i = 0; i < n_vr; i++) {
        double *v = real_of(&((Unit *)c)->s, vr[i], 1);
        if (v == NULL) {
            log_error(c, "no settable Float64 of this value reference");
            return fmi3Error;
        }
        *v = values[i];
    }
    return fmi3OK;
}

fmi3Status fmi3GetInt32(fmi3Instance c, const fmi3ValueReference vr[], size_t n_vr,
                        fmi3Int32 values[], size_t n_values) {
    if (!scalars(c, n_vr, n_values)) {
        return fmi3Error;
    }
    for (size_t i = 0; i < n_vr; i++) {
        int *v = integer_of(&((Unit *)c)->s, vr[i]);
        if (v == NULL) {
            return fmi3Error;
        }
        values[i] = *v;
    }
    return fmi3OK;
}

fmi3Status fmi3SetInt32(fmi3Instance c, const fmi3ValueReference vr[], size_t n_vr,
                        const fmi3Int32 values[], size_t n_values) {
    if (!scalars(c, n_vr, n_values)) {
        return fmi3Error;
    }
    for (size_t i = 0; i < n_vr; i++) {
        int *v = integer_of(&((Unit *)c)->s, vr[i]);
        if (v == NULL) {
            return fmi3Error;
        }
        *v = values[i];
    }
    return fmi3OK;
}

fmi3Status fmi3GetString(fmi3Instance c, const fmi3ValueReference vr[], size_t n_vr,
                         fmi3String values[], size_t n_values) {
    if (!scalars(c, n_vr, n_values)) {
        return fmi3Error;
    }
    for (size_t i = 0; i < n_vr; i++) {
        if (vr[i] != VR_CRASH_MARKER) {
            return fmi3Error;
        }
        values[i] = ((Unit *)c)->s.crash_marker;
    }
    return fmi3OK;
}

fmi3Status fmi3SetString(fmi3Instance c, const fmi3ValueReference vr[], size_t n_vr,
                         const fmi3String values[], size_t n_values) {
    if (!scalars(c, n_vr, n_values)) {
        return fmi3Error;
    }
    for (size_t i = 0; i < n_vr; i++) {
        if (!set_string(&((Unit *)c)->s, vr[i], values[i])) {
            return fmi3Error;
        }
    }
    return fmi3OK;
}

fmi3Status fmi3DoStep(fmi3Instance c, fmi3Float64 t, fmi3Float64 h, fmi3Boolean no_prior,
                      fmi3Boolean *event_handling_needed, fmi3Boolean *terminate,
                      fmi3Boolean *early_return, fmi3Float64 *last_successful_time) {
    (void)no_prior;
    Unit *u = c;
    char message[160];
    *event_handling_needed = fmi3False;
    *terminate = fmi3False;
    *early_return = fmi3False;
    if (step_unit(&u->s, t, h, message, sizeof message)) {
        log_error(u, message);
        *last_successful_time = u->s.time;
        return fmi3Error;
    }
    *last_successful_time = u->s.time;
    return fmi3OK;
}

fmi3Status fmi3EnterStepMode(fmi3Instance c) { (void)c; return fmi3OK; }

/* The state: unit.h's copy of the struct, or an error without state support. */
static fmi3Status no_state(fmi3Instance c) {
    log_error(c, "this unit cannot get, set or serialize its state");
    return fmi3Error;
}

fmi3Status fmi3GetFMUState(fmi3Instance c, fmi3FMUState *state) {
    if (!STATE_SUPPORT) {
        return no_state(c);
    }
    return copy_state(state, &((Unit *)c)->s) ? fmi3OK : fmi3Error;
}

fmi3Status fmi3SetFMUState(fmi3Instance c, fmi3FMUState state) {
    if (!STATE_SUPPORT) {
        return no_state(c);
    }
    ((Unit *)c)->s = *(const State *)state;
    return fmi3OK;
}

fmi3Status fmi3FreeFMUState(fmi3Instance c, fmi3FMUState *state) {
    (void)c;
    free(*state);
    *state = NULL;
    return fmi3OK;
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance c, fmi3FMUState state, size_t *size) {
    (void)state;
    if (!STATE_SUPPORT) {
        return no_state(c);
    }
    *size = sizeof(State);
    return fmi3OK;
}

fmi3Status fmi3SerializeFMUState(fmi3Instance c, fmi3FMUState state, fmi3Byte bytes[],
                                 size_t size) {
    if (!STATE_SUPPORT) {
        return no_state(c);
    }
    if (size != sizeof(State)) {
        return fmi3Error;
    }
    memcpy(bytes, state, sizeof(State));
    return fmi3OK;
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance c, const fmi3Byte bytes[], size_t size,
                                   fmi3FMUState *state) {
    if (!STATE_SUPPORT) {
        return no_state(c);
    }
    if (size != sizeof(State)) {
        log_error(c, "a serialized state of another size than this unit's");
        return fmi3Error;
    }
    return copy_state(state, bytes) ? fmi3OK : fmi3Error;
}

/* The rest of the API: not supported by this unit. */

fmi3Status fmi3EnterEventMode(fmi3Instance c) { return unsupported(c, "fmi3EnterEventMode"); }

/* The getters and setters of the other types, all alike but for the type. */
#define UNSUPPORTED_ACCESSORS(T)                                                               \
    fmi3Status fmi3Get##T(fmi3Instance c, const fmi3ValueReference vr[], size_t n_vr,         \
                          fmi3##T values[], size_t n_values) {                                 \
        (void)vr; (void)n_vr; (void)values; (void)n_values;                                    \
        return unsupported(c, "fmi3Get" #T);                                                   \
    }                                                                                          \
    fmi3Status fmi3Set##T(fmi3Instance c, const fmi3ValueReference vr[], size_t n_vr,         \
                          const fmi3##T values[], size_t n_values) {                           \
        (void)vr; (void)n_vr; (void)values; (void)n_values;                                    \
        return unsupported(c, "fmi3Set" #T);                                                   \
    }

UNSUPPORTED_ACCESSORS(Float32)
UNSUPPORTED_ACCESSORS(Int8)
UNSUPPORTED_ACCESSORS(UInt8)
UNSUPPORTED_ACCESSORS(Int16)
UNSUPPORTED_ACCESSORS(UInt16)
UNSUPPORTED_ACCESSORS(UInt32)
UNSUPPORTED_ACCESSORS(Int64)
UNSUPPORTED_ACCESSORS(UInt64)
UNSUPPORTED_ACCESSORS(Boolean)

fmi3Status fmi3GetBinary(fmi3Instance c, const fmi3ValueReference vr[], size_t n_vr,
                         size_t sizes[], fmi3Binary values[], size_t n_values) {
    (void)vr; (void)n_vr; (void)sizes; (void)values; (void)n_values;
    return unsupported(c, "fmi3GetBinary");
}

fmi3Status fmi3SetBinary(fmi3Instance c, const fmi3ValueReference vr[], size_t n_vr,
                         const size_t sizes[], const fmi3Binary values[], size_t n_values) {
    (void)vr; (void)n_vr; (void)sizes; (void)values; (void)n_values;
    return unsupported(c, "fmi3SetBinary");
}

fmi3Status fmi3GetClock(fmi3Instance c, const fmi3ValueReference vr[], size_t n_vr,
                        fmi3Clock values[]) {
    (void)vr; (void)n_vr; (void)values;
    return unsupported(c, "fmi3GetClock");
}

fmi3Status fmi3SetClock(fmi3Instance c, const fmi3ValueReference vr[], size_t n_vr,
                        const fmi3Clock values[]) {
    (void)vr; (void)n_vr; (void)values;
    return unsupported(c, "fmi3SetClock");
}

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance c, fmi3ValueReference vr,
                                               size_t *n) {
    (void)vr; (void)n;
    return unsupported(c, "fmi3GetNumberOfVariableDependencies");
}

fmi3Status fmi3GetVariableDependencies(fmi3Instance c, fmi3ValueReference dependent,
                                       size_t element_of_dependent[],
                                       fmi3ValueReference independents[],
                                       size_t element_of_independents[],
                                       fmi3DependencyKind kinds[], size_t n) {
    (void)dependent; (void)element_of_dependent; (void)independents;
    (void)element_of_independents; (void)kinds; (void)n;
    return unsupported(c, "fmi3GetVariableDependencies");
}

fmi3Status fmi3GetDirectionalDerivative(fmi3Instance c, const fmi3ValueReference unknowns[],
                                        size_t n_unknowns, const fmi3ValueReference knowns[],
                                        size_t n_knowns, const fmi3Float64 seed[],
                                        size_t n_seed, fmi3Float64 sensitivity[],
                                        size_t n_sensitivity) {
    (void)unknowns; (void)n_unknowns; (void)knowns; (void)n_knowns; (void)seed; (void)n_seed;
    (void)sensitivity; (void)n_sensitivity;
    return unsupported(c, "fmi3GetDirectionalDerivative");
}

fmi3Status fmi3GetAdjointDerivative(fmi3Instance c, const fmi3ValueReference unknowns[],
                                    size_t n_unknowns, const fmi3ValueReference knowns[],
                                    size_t n_knowns, const fmi3Float64 seed[], size_t n_seed,
                                    fmi3Float64 sensitivity[], size_t n_sensitivity) {
    (void)unknowns; (void)n_unknowns; (void)knowns; (void)n_knowns; (void)seed; (void)n_seed;
    (void)sensitivity; (void)n_sensitivity;
    return unsupported(c, "fmi3GetAdjointDerivative");
}

fmi3Status fmi3EnterConfigurationMode(fmi3Instance c) {
    return unsupported(c, "fmi3EnterConfigurationMode");
}

fmi3Status fmi3ExitConfigurationMode(fmi3Instance c) {
    return unsupported(c, "fmi3ExitConfigurationMode");
}

fmi3Status fmi3GetIntervalDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t n_vr,
                                  fmi3Float64 intervals[], fmi3IntervalQualifier qualifiers[]) {
    (void)vr; (void)n_vr; (void)intervals; (void)qualifiers;
    return unsupported(c, "fmi3GetIntervalDecimal");
}

fmi3Status fmi3GetIntervalFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t n_vr,
                                   fmi3UInt64 counters[], fmi3UInt64 resolutions[],
                                   fmi3IntervalQualifier qualifiers[]) {
    (void)vr; (void)n_vr; (void)counters; (void)resolutions; (void)qualifiers;
    return unsupported(c, "fmi3GetIntervalFraction");
}

fmi3Status fmi3GetShiftDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t n_vr,
                               fmi3Float64 shifts[]) {
    (void)vr; (void)n_vr; (void)shifts;
    return unsupported(c, "fmi3GetShiftDecimal");
}

fmi3Status fmi3GetShiftFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t n_vr,
                                fmi3UInt64 counters[], fmi3UInt64 resolutions[]) {
    (void)vr; (void)n_vr; (void)counters; (void)resolutions;
    return unsupported(c, "fmi3GetShiftFraction");
}

fmi3Status fmi3SetIntervalDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t n_vr,
                                  const fmi3Float64 intervals[]) {
    (void)vr; (void)n_vr; (void)intervals;
    return unsupported(c, "fmi3SetIntervalDecimal");
}

fmi3Status fmi3SetIntervalFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t n_vr,
                                   const fmi3UInt64 counters[],
                                   const fmi3UInt64 resolutions[]) {
    (void)vr; (void)n_vr; (void)counters; (void)resolutions;
    return unsupported(c, "fmi3SetIntervalFraction");
}

fmi3Status fmi3SetShiftDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t n_vr,
                               const fmi3Float64 shifts[]) {
    (void)vr; (void)n_vr; (void)shifts;
    return unsupported(c, "fmi3SetShiftDecimal");
}

fmi3Status fmi3SetShiftFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t n_vr,
                                const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]) {
    (void)vr; (void)n_vr; (void)counters; (void)resolutions;
    return unsupported(c, "fmi3SetShiftFraction");
}

fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance c) {
    return unsupported(c, "fmi3EvaluateDiscreteStates");
}

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance c, fmi3Boolean *need_update,
                                    fmi3Boolean *terminate, fmi3Boolean *nominals_changed,
                                    fmi3Boolean *values_changed,
                                    fmi3Boolean *next_event_time_defined,
                                    fmi3Float64 *next_event_time) {
    (void)need_update; (void)terminate; (void)nominals_changed; (void)values_changed;
    (void)next_event_time_defined; (void)next_event_time;
    return unsupported(c, "fmi3UpdateDiscreteStates");
}

fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance c) {
    return unsupported(c, "fmi3EnterContinuousTimeMode");
}

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance c, fmi3Boolean no_prior,
                                       fmi3Boolean *enter_event_mode, fmi3Boolean *terminate) {
    (void)no_prior; (void)enter_event_mode; (void)terminate;
    return unsupported(c, "fmi3CompletedIntegratorStep");
}

fmi3Status fmi3SetTime(fmi3Instance c, fmi3Float64 time) {
    (void)time;
    return unsupported(c, "fmi3SetTime");
}

fmi3Status fmi3SetContinuousStates(fmi3Instance c, const fmi3Float64 states[], size_t n) {
    (void)states; (void)n;
    return unsupported(c, "fmi3SetContinuousStates");
}

fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance c, fmi3Float64 derivatives[],
                                             size_t n) {
    (void)derivatives; (void)n;
    return unsupported(c, "fmi3GetContinuousStateDerivatives");
}

fmi3Status fmi3GetEventIndicators(fmi3Instance c, fmi3Float64 indicators[], size_t n) {
    (void)indicators; (void)n;
    return unsupported(c, "fmi3GetEventIndicators");
}

fmi3Status fmi3GetContinuousStates(fmi3Instance c, fmi3Float64 states[], size_t n) {
    (void)states; (void)n;
    return unsupported(c, "fmi3GetContinuousStates");
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance c, fmi3Float64 nominals[],
                                             size_t n) {
    (void)nominals; (void)n;
    return unsupported(c, "fmi3GetNominalsOfContinuousStates");
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance c, size_t *n) {
    (void)n;
    return unsupported(c, "fmi3GetNumberOfEventIndicators");
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance c, size_t *n) {
    (void)n;
    return unsupported(c, "fmi3GetNumberOfContinuousStates");
}

fmi3Status fmi3GetOutputDerivatives(fmi3Instance c, const fmi3ValueReference vr[],
                                    size_t n_vr, const fmi3Int32 orders[],
                                    fmi3Float64 values[], size_t n_values) {
    (void)vr; (void)n_vr; (void)orders; (void)values; (void)n_values;
    return unsupported(c, "fmi3GetOutputDerivatives");
}

fmi3Status fmi3ActivateModelPartition(fmi3Instance c, fmi3ValueReference clock,
                                      fmi3Float64 activation_time) {
    (void)clock; (void)activation_time;
    return unsupported(c, "fmi3ActivateModelPartition");
}
