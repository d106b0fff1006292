/* A test unit for the plant's place: not the paper's model (docs/model.md §6) but a plain one,
 * enough to close the loop: each side's speed driven by its wheel torque against a rolling
 * resistance that grows with the terrain's a2, the lateral speed damped by a1, the disturbance
 * added on the three rows, the arm's joints as damped inertias (link 2 about joint 2,
 * i_r + m2 ell^2, for both) under gravity, and the pose
 * integrated from the speeds (semi-implicit Euler over each step). It starts from the
 * scenario's initial state, which the host sets through its initial_* parameters. Built at
 * test time by build_units.py; the FMI functions around it: unit.h. */

enum {
    /* Inputs: u(k), the terrain, the disturbance. */
    U1, U2, TAU1, TAU2, A1, A2, EPS1, EPS2, EPS3,
    /* Outputs: the state. */
    X, Y, THETA, PHI1, PHI2, Q1, Q2, ETA1, ETA2, ETA3, DQ1, DQ2,
    /* Parameters: the robot's constants, then the initial state (x .. dq2). */
    M_TOT, C, R, M2, G, ELL, I_R, INITIAL,
    N_REALS = INITIAL + 12
};

/* No state of its own besides the Reals (one unused double: C has no empty arrays). */
enum { N_EXTRA = 1 };

/* The resistance per unit speed and a [N s/m], the joints' damping [N m s/rad]. */
#define ROLLING 400.0
#define SLIP 2000.0
#define JOINT_DAMPING 20.0

static const double DEFAULTS[N_REALS] = {0.0};

#include "unit.h"

static int is_output(unsigned int vr) { return vr >= X && vr <= DQ2; }

static void model_init(State *s) {
    memcpy(&s->reals[X], &s->reals[INITIAL], 12 * sizeof(double));
}

static void model_step(State *s, double h) {
    double *x = s->reals;
    double inertia = x[I_R] + x[M2] * x[ELL] * x[ELL];
    x[ETA1] += h * (x[U1] / x[R] - ROLLING * x[A2] * x[ETA1] + x[EPS1]) / x[M_TOT];
    x[ETA2] += h * (x[U2] / x[R] - ROLLING * x[A2] * x[ETA2] + x[EPS2]) / x[M_TOT];
    x[ETA3] += h * (-SLIP * x[A1] * x[ETA3] + x[EPS3]) / x[M_TOT];
    x[DQ1] += h * (x[TAU1] - JOINT_DAMPING * x[DQ1]) / inertia;
    x[DQ2] += h * (x[TAU2] - JOINT_DAMPING * x[DQ2] - x[M2] * x[G] * x[ELL] * cos(x[Q2])) / inertia;
    double v = x[ETA1] + x[ETA2], omega = (x[ETA1] - x[ETA2]) / x[C];
    x[THETA] += h * omega;
    x[X] += h * (v * cos(x[THETA]) - x[ETA3] * sin(x[THETA]));
    x[Y] += h * (v * sin(x[THETA]) + x[ETA3] * cos(x[THETA]));
    x[PHI1] += h * x[ETA1] / x[R];
    x[PHI2] += h * x[ETA2] / x[R];
    x[Q1] += h * x[DQ1];
    x[Q2] += h * x[DQ2];
}
