/* What the test units share (pd_unit.c, plant_unit.c): every FMI 2.0 common and co-simulation
 * function, as FMI requires whatever the capability flags say, around a model that the unit's
 * source defines before it includes this file:
 *
 *   N_REALS            its Real variables, value references 0 .. N_REALS-1
 *   N_EXTRA            doubles of state of its own besides them
 *   DEFAULTS           the Reals' values at instantiation
 *   is_output(vr)      whether Real vr is an output (which fmi2SetReal refuses)
 *   model_init(s)      at fmi2ExitInitializationMode, from the parameters set
 *   model_step(s, h)   one step of h seconds from s->time, the inputs set
 *
 * The unit's state is one plain struct without pointers (`State`), so that its serialized
 * form can be restored in another process; built with -DSKIDSIM_NO_STATE the unit says it
 * cannot get, set or serialize its state (build_units.py writes the flags false) and those
 * calls fail.
 *
 * Test hooks (parameters of every unit): fail_at_step makes doStep return fmi2Error at that
 * step; crash_at_step with crash_marker crashes the process (SIGSEGV) at that step if the
 * marker file does not exist yet, after creating it, so that a restarted process goes past
 * it. */

#include <math.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

/* Integer and String parameters: the test hooks. */
enum { VR_FAIL_AT_STEP = 100, VR_CRASH_AT_STEP = 101, VR_CRASH_MARKER = 102 };

#define MARKER_LEN 512

typedef struct {
    double reals[N_REALS];
    double extra[N_EXTRA];
    /* The time the next doStep must start at, and the steps done. */
    double time;
    long long steps;
    int fail_at_step;
    int crash_at_step;
    char crash_marker[MARKER_LEN];
} State;

static int is_output(fmi2ValueReference vr);
static void model_init(State *s);
static void model_step(State *s, double h);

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

static void start_state(State *s) {
    memset(s, 0, sizeof *s);
    memcpy(s->reals, DEFAULTS, sizeof s->reals);
    s->fail_at_step = -1;
    s->crash_at_step = -1;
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
        if (vr[i] >= N_REALS) {
            log_error(c, "no Real of this value reference");
            return fmi2Error;
        }
        value[i] = ((Unit *)c)->s.reals[vr[i]];
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                       const fmi2Real value[]) {
    for (size_t i = 0; i < n; i++) {
        if (vr[i] >= N_REALS || is_output(vr[i])) {
            log_error(c, "no settable Real of this value reference");
            return fmi2Error;
        }
        ((Unit *)c)->s.reals[vr[i]] = value[i];
    }
    return fmi2OK;
}

static int *integer_of(State *s, fmi2ValueReference vr) {
    if (vr == VR_FAIL_AT_STEP) {
        return &s->fail_at_step;
    }
    if (vr == VR_CRASH_AT_STEP) {
        return &s->crash_at_step;
    }
    return NULL;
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
        if (vr[i] != VR_CRASH_MARKER || strlen(value[i]) >= MARKER_LEN) {
            return fmi2Error;
        }
        strcpy(((Unit *)c)->s.crash_marker, value[i]);
    }
    return fmi2OK;
}

/* The test hook: a crash in native code, once per marker file. */
static void crash_once(const State *s) {
    if (s->crash_marker[0] == '\0') {
        return;
    }
    FILE *marker = fopen(s->crash_marker, "r");
    if (marker != NULL) {
        fclose(marker);
        return;
    }
    marker = fopen(s->crash_marker, "w");
    if (marker != NULL) {
        fclose(marker);
    }
    raise(SIGSEGV);
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean no_prior) {
    (void)no_prior;
    Unit *u = c;
    State *s = &u->s;
    /* A step must start where the last one ended: a restored state knows its time. */
    if (fabs(t - s->time) > 1e-9 * (1.0 + fabs(t))) {
        char message[160];
        snprintf(message, sizeof message, "doStep at t = %.9g s, but the unit is at %.9g s",
                 t, s->time);
        log_error(u, message);
        return fmi2Error;
    }
    if (s->steps == s->fail_at_step) {
        log_error(u, "fail_at_step reached");
        return fmi2Error;
    }
    if (s->steps == s->crash_at_step) {
        crash_once(s);
    }
    model_step(s, h);
    s->time = t + h;
    s->steps += 1;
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

/* The state: a copy of the plain struct (no pointers in it, so its bytes mean the same in
 * another process). Without state support every one of these fails. */
#ifdef SKIDSIM_NO_STATE
#define STATE_SUPPORT 0
#else
#define STATE_SUPPORT 1
#endif

static fmi2Status no_state(fmi2Component c) {
    log_error(c, "this unit cannot get, set or serialize its state");
    return fmi2Error;
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *state) {
    if (!STATE_SUPPORT) {
        return no_state(c);
    }
    State *copy = *state != NULL ? *state : malloc(sizeof(State));
    if (copy == NULL) {
        return fmi2Error;
    }
    *copy = ((Unit *)c)->s;
    *state = copy;
    return fmi2OK;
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
    State *copy = *state != NULL ? *state : malloc(sizeof(State));
    if (copy == NULL) {
        return fmi2Error;
    }
    memcpy(copy, bytes, sizeof(State));
    *state = copy;
    return fmi2OK;
}
