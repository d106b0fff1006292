/* A test unit: the platform PD law of clients/python/examples/pd_controller.py (PlatformPd) as
 * an FMI 2.0 or 3.0 co-simulation unit, with an integral term on e_x (ki_x, 0 by default),
 * built at test time by build_units.py and hosted by skidsim.fmu (docs/components.md, "FMUs").
 * The FMI functions around it: unit.h. */

/* Value references of the Reals, as build_units.py writes them into modelDescription.xml. */
enum {
    /* Inputs: the tracking errors, the measured speeds and q2, the reference's. */
    E_X, E_Y, E_THETA, E_Q1, E_Q2, ETA1, ETA2, DQ1, DQ2, Q2, V_D, OMEGA_D, QDOT_RD1, QDOT_RD2,
    /* Outputs: the plant's input. */
    U1, U2, TAU1, TAU2,
    /* Parameters: the gains, then the robot's constants (set by the host from the scenario). */
    KP_X, KD_X, KP_THETA, KP_Y, KD_THETA, KP_Q, KD_Q, KI_X, C, R, M2, G, ELL,
    N_REALS
};

/* The integral of e_x over the steps done [m s]. */
enum { INTEGRAL, N_EXTRA };

/* PlatformPd's gains. */
static const double DEFAULTS[N_REALS] = {
    [KP_X] = 800.0, [KD_X] = 600.0, [KP_THETA] = 3000.0, [KP_Y] = 1500.0, [KD_THETA] = 600.0,
    [KP_Q] = 400.0, [KD_Q] = 60.0,
};

#include "unit.h"

static int is_output(unsigned int vr) { return vr >= U1 && vr <= TAU2; }

static void model_init(State *s) { (void)s; }

/* The law, in the order of operations of PlatformPd.step (so that the outputs are the same
 * bits): a forward force from e_x (and its integral) and the speed error, a yaw moment from
 * e_theta, e_y and the turn-rate error, PD with gravity compensation on the arm. */
static void model_step(State *s, double h) {
    double *x = s->reals;
    double v = x[ETA1] + x[ETA2];
    double omega = (x[ETA1] - x[ETA2]) / x[C];
    double force = -x[KP_X] * x[E_X] + x[KD_X] * (x[V_D] * cos(x[E_THETA]) - v);
    if (x[KI_X] != 0.0) {
        force = force - x[KI_X] * s->extra[INTEGRAL];
    }
    double moment = -x[KP_THETA] * x[E_THETA] - x[KP_Y] * x[E_Y]
                    + x[KD_THETA] * (x[OMEGA_D] - omega);
    x[U1] = x[R] * (force + moment / x[C]) / 2.0;
    x[U2] = x[R] * (force - moment / x[C]) / 2.0;
    double gravity = x[M2] * x[G] * x[ELL] * cos(x[Q2]);
    x[TAU1] = -x[KP_Q] * x[E_Q1] - x[KD_Q] * (x[DQ1] - x[QDOT_RD1]);
    x[TAU2] = -x[KP_Q] * x[E_Q2] - x[KD_Q] * (x[DQ2] - x[QDOT_RD2]) + gravity;
    s->extra[INTEGRAL] += x[E_X] * h;
}
