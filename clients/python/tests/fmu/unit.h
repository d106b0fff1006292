/* What the test units share (pd_unit.c, plant_unit.c) whatever their FMI version: the unit's
 * state, its variables, its step and its test hooks, around a model that the unit's source
 * defines before it includes this file:
 *
 *   N_REALS            its Real variables, value references 0 .. N_REALS-1
 *   N_EXTRA            doubles of state of its own besides them
 *   DEFAULTS           the Reals' values at instantiation
 *   is_output(vr)      whether Real vr is an output (which the host may not set)
 *   model_init(s)      at the end of initialization, from the parameters set
 *   model_step(s, h)   one step of h seconds from s->time, the inputs set
 *
 * The FMI functions around it are fmi2_unit.h's, or fmi3_unit.h's when the unit is built with
 * -DSKIDSIM_FMI3 (build_units.py), included at the end of this file: the version-specific
 * code is there only.
 *
 * The unit's state is one plain struct without pointers (`State`), so that its serialized
 * form can be restored in another process; built with -DSKIDSIM_NO_STATE the unit says it
 * cannot get, set or serialize its state (build_units.py writes the flags false) and those
 * calls fail.
 *
 * Test hooks (parameters of every unit): fail_at_step makes doStep return an error at that
 * step; hang_at_step makes doStep block at that step until the process is killed (a unit
 * that never returns); crash_at_step with crash_marker crashes the process (SIGSEGV) at that
 * step if the marker file does not exist yet, after creating it, so that a restarted process
 * goes past it. */

#include <math.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

/* Integer and String parameters: the test hooks. */
enum { VR_FAIL_AT_STEP = 100, VR_CRASH_AT_STEP = 101, VR_CRASH_MARKER = 102,
       VR_HANG_AT_STEP = 103 };

#define MARKER_LEN 512

typedef struct {
    double reals[N_REALS];
    double extra[N_EXTRA];
    /* The time the next doStep must start at, and the steps done. */
    double time;
    long long steps;
    int fail_at_step;
    int crash_at_step;
    int hang_at_step;
    char crash_marker[MARKER_LEN];
} State;

static int is_output(unsigned int vr);
static void model_init(State *s);
static void model_step(State *s, double h);

static void start_state(State *s) {
    memset(s, 0, sizeof *s);
    memcpy(s->reals, DEFAULTS, sizeof s->reals);
    s->fail_at_step = -1;
    s->crash_at_step = -1;
    s->hang_at_step = -1;
}

/* The Real of value reference vr, NULL if there is none (or it is an output and `set`). */
static double *real_of(State *s, unsigned int vr, int set) {
    return vr >= N_REALS || (set && is_output(vr)) ? NULL : &s->reals[vr];
}

/* The Integer parameter of value reference vr, NULL if there is none. */
static int *integer_of(State *s, unsigned int vr) {
    switch (vr) {
    case VR_FAIL_AT_STEP: return &s->fail_at_step;
    case VR_CRASH_AT_STEP: return &s->crash_at_step;
    case VR_HANG_AT_STEP: return &s->hang_at_step;
    default: return NULL;
    }
}

/* Sets the String parameter of value reference vr: 0 if there is none or it does not fit. */
static int set_string(State *s, unsigned int vr, const char *value) {
    if (vr != VR_CRASH_MARKER || strlen(value) >= MARKER_LEN) {
        return 0;
    }
    strcpy(s->crash_marker, value);
    return 1;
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

/* The test hook: a doStep that never returns (a signal that is handled returns from pause(),
 * and the unit waits again; SIGKILL ends it). */
static void hang(void) {
    for (;;) {
        pause();
    }
}

/* One doStep from t over h: 1 and the message in `message` if the step cannot be done. */
static int step_unit(State *s, double t, double h, char *message, size_t size) {
    /* A step must start where the last one ended: a restored state knows its time. */
    if (fabs(t - s->time) > 1e-9 * (1.0 + fabs(t))) {
        snprintf(message, size, "doStep at t = %.9g s, but the unit is at %.9g s", t, s->time);
        return 1;
    }
    if (s->steps == s->fail_at_step) {
        snprintf(message, size, "fail_at_step reached");
        return 1;
    }
    if (s->steps == s->crash_at_step) {
        crash_once(s);
    }
    if (s->steps == s->hang_at_step) {
        hang();
    }
    model_step(s, h);
    s->time = t + h;
    s->steps += 1;
    return 0;
}

/* The state calls: a copy of the plain struct (no pointers in it, so its bytes mean the same
 * in another process). Without state support every one of them fails. */
#ifdef SKIDSIM_NO_STATE
#define STATE_SUPPORT 0
#else
#define STATE_SUPPORT 1
#endif

/* A copy of s in *copy (allocated if NULL): 0 if out of memory. */
static int copy_state(void **copy, const void *s) {
    State *to = *copy != NULL ? *copy : malloc(sizeof(State));
    if (to == NULL) {
        return 0;
    }
    memcpy(to, s, sizeof(State));
    *copy = to;
    return 1;
}

#ifdef SKIDSIM_FMI3
#include "fmi3_unit.h"
#else
#include "fmi2_unit.h"
#endif
