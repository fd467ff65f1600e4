/* The omniwheel's discrete rollers and their rolling resistance (plant.h, sim_hw/plant/omniwheel.py
 * for the physics, the values and their sources; docs/model.md, "Imperfections (IMU and
 * wheel)").
 *
 * Rollers: n barrel rollers whose profile is the wheel's circle of radius R (the usual
 * omniwheel roller shape), separated by gaps of roller_gap rad of wheel angle. On a roller
 * the wheel's centre is R above the ground; over a gap the wheel pivots on the nearer
 * roller's end, which sits at radius R: h = R cos(d), d the wheel angle past that end. The
 * robot's weight then acts through the potential V = (m_w + m_b) g cos(gamma) h(psi1),
 * psi1 = theta1 + phi1 the wheel's rotation (x = R psi1, plant.wheel_xy), a generalized
 * force -dV/dpsi1 on theta1 and on phi1 (quasi-static: the hub's vertical kinetic energy,
 * at most sin^2(gap / 2) of the rolling one, 6e-4 at the assumed gap, is left out).
 *
 * Rolling resistance: a force C_rr N against each direction of rolling at the contact,
 * N = (m_w + m_b) g cos(gamma) (quasi-static), on x = R psi1 and y = r (theta2 + phi2);
 * sign(v) is tanh(v / rolling_speed) so that the step stays smooth for RK4. */
#include <math.h>

#include "plant.h"

#define OMNI_PI 3.14159265358979323846

double omniwheel_height(const plant_params_t *p, double psi, double *slope) {
    double pitch = 2.0 * OMNI_PI / p->n_rollers;   /* wheel angle per roller */
    double w = psi - pitch * floor(psi / pitch + 0.5); /* from the nearest roller's centre */
    double d = fabs(w) - 0.5 * (pitch - p->roller_gap); /* past that roller's end */
    if (d <= 0.0) {
        *slope = 0.0;
        return p->R;
    }
    *slope = (w > 0.0 ? -1.0 : 1.0) * p->R * sin(d);
    return p->R * cos(d);
}

void omniwheel_forces(const plant_params_t *p, const double state[8], double rhs[4]) {
    double weight = (p->m_w + p->m_b) * p->g * cos(p->gamma); /* N, also the normal force */
    if (p->n_rollers > 0) {
        double slope;
        (void)omniwheel_height(p, state[0] + state[2], &slope);
        double q = -weight * slope;
        rhs[0] += q;
        rhs[2] += q;
    }
    if (p->rolling_resistance > 0.0) {
        double f = p->rolling_resistance * weight;
        double vx = p->R * (state[4] + state[6]);
        double vy = p->r * (state[5] + state[7]);
        double qx = -f * p->R * tanh(vx / p->rolling_speed);
        double qy = -f * p->r * tanh(vy / p->rolling_speed);
        rhs[0] += qx;
        rhs[2] += qx;
        rhs[1] += qy;
        rhs[3] += qy;
    }
}

/* ---- Slip ("wheel_slip"; sim_hw/plant/omniwheel.py for the law, the values and their sources).
 *
 * The contact sticks while the force that rolling without slip needs (plant_contact_force,
 * at each step's start) lies in the friction cone |F_t| <= mu_s N: then the step is the
 * paper's, unchanged. Outside the cone the contact slides: s = [s_x, s_y] and its rate sd
 * join the state (derivation.derive_slip: M qdd + Mqs sdd = rhs, Mqs^T qdd + Mss sdd =
 * rhs_s + F_t) and the ground's tangential force is Coulomb's F_t = mu_k N dir, dir
 * opposite to the slip velocity (at the onset, when sd = 0, along the force the constraint
 * needed). N comes out of the same linear solve (it depends on the accelerations). dir is
 * held over each RK4 sub-step so that RK4 integrates a smooth system; when the slip
 * velocity has turned past zero against dir by a sub-step's end the contact sticks again
 * (sd := 0: a loss of at most mu_k N h / m of slip speed) and the rest of the step is the
 * no-slip one.
 * The friction's power is integrated with the step (work, dissipated). */

#define SLIP_Y 13 /* q (4), s (2), qd (4), sd (2), work */
/* RK4 sub-steps per step while sliding: with the contact free the rollers keep only their
 * own inertia I_rx against the viscous mu_g + mu_2 (Table II: a time constant of 0.32 ms),
 * beyond RK4's stability at 1 ms (dt / tau < 2.8); at 0.1 ms dt / tau = 0.32. */
#define SLIP_SUBSTEPS 10

/* Solve A x = b, A n x n row-major (n <= 6), Gaussian elimination with partial pivoting. */
static int solve_lu(double *A, double *b, double *x, int n) {
    for (int k = 0; k < n; ++k) {
        int piv = k;
        for (int i = k + 1; i < n; ++i)
            if (fabs(A[n * i + k]) > fabs(A[n * piv + k])) piv = i;
        if (!(fabs(A[n * piv + k]) > 0.0)) return -1;
        if (piv != k) {
            for (int j = 0; j < n; ++j) {
                double t = A[n * k + j];
                A[n * k + j] = A[n * piv + j];
                A[n * piv + j] = t;
            }
            double t = b[k];
            b[k] = b[piv];
            b[piv] = t;
        }
        for (int i = k + 1; i < n; ++i) {
            double f = A[n * i + k] / A[n * k + k];
            for (int j = k; j < n; ++j) A[n * i + j] -= f * A[n * k + j];
            b[i] -= f * b[k];
        }
    }
    for (int i = n - 1; i >= 0; --i) {
        double sum = b[i];
        for (int j = i + 1; j < n; ++j) sum -= A[n * i + j] * x[j];
        x[i] = sum / A[n * i + i];
    }
    return 0;
}

/* The accelerations [qdd, sdd] and the normal force with friction mu N dir at the contact. */
static int slide_accelerations(const plant_params_t *p, const double y[SLIP_Y],
                               const double u[2], const double f_body[3], const double dir[2],
                               double mu, double acc[6], double *normal) {
    double M[16], rhs[4], Mqs[8], Mss[4], rhs_s[2], nrm[5], st[8];
    for (int i = 0; i < 4; ++i) {
        st[i] = y[i];
        st[4 + i] = y[6 + i];
    }
    plant_mass_matrix(p, st, M);
    plant_rhs(p, st, st + 4, u, f_body, rhs);
    if (p->n_rollers > 0 || p->rolling_resistance > 0.0) omniwheel_forces(p, st, rhs);
    plant_slip_terms(p, st, st + 4, f_body, Mqs, Mss, rhs_s, nrm);
    double A[36], b[6];
    for (int i = 0; i < 4; ++i) {
        for (int j = 0; j < 4; ++j) A[6 * i + j] = M[4 * i + j];
        for (int k = 0; k < 2; ++k) A[6 * i + 4 + k] = Mqs[2 * i + k];
        b[i] = rhs[i];
    }
    for (int k = 0; k < 2; ++k) {
        /* Mqs^T qdd + Mss sdd = rhs_s + mu dir (normal[0] + normal[1..4] . qdd) */
        for (int j = 0; j < 4; ++j) A[6 * (4 + k) + j] = Mqs[2 * j + k] - mu * dir[k] * nrm[1 + j];
        for (int l = 0; l < 2; ++l) A[6 * (4 + k) + 4 + l] = Mss[2 * k + l];
        b[4 + k] = rhs_s[k] + mu * dir[k] * nrm[0];
    }
    if (solve_lu(A, b, acc, 6) != 0) return -1;
    double n = nrm[0];
    for (int j = 0; j < 4; ++j) n += nrm[1 + j] * acc[j];
    *normal = n;
    return 0;
}

static int slide_derivative(const plant_params_t *p, const double y[SLIP_Y], const double u[2],
                            const double f_body[3], const double dir[2], double dy[SLIP_Y]) {
    double acc[6], normal, mu = p->slip_mu_k;
    if (slide_accelerations(p, y, u, f_body, dir, mu, acc, &normal) != 0) return -1;
    if (normal < 0.0) { /* lifted off (flagged by the report): no friction */
        mu = 0.0;
        if (slide_accelerations(p, y, u, f_body, dir, mu, acc, &normal) != 0) return -1;
    }
    for (int i = 0; i < 6; ++i) {
        dy[i] = y[6 + i];
        dy[6 + i] = acc[i];
    }
    /* the friction's power, dissipated: -F_t . sd >= 0 (dir opposes sd) */
    dy[12] = -mu * normal * (dir[0] * y[10] + dir[1] * y[11]);
    return 0;
}

int omniwheel_slip_step(const plant_params_t *p, double state[8], const double u[2],
                        const double f_body[3], double dt, const double force[3],
                        plant_report_t *report, double *covered) {
    plant_slip_t *c = p->slip;
    double tangential = sqrt(force[0] * force[0] + force[1] * force[1]);
    if (!c->sliding) {
        /* sticks while the cone holds; a lifted wheel (N <= 0) is flagged, not flown */
        if (!(force[2] > 0.0) || tangential <= p->slip_mu_s * force[2]) return 0;
        c->sliding = 1;
        c->sd[0] = c->sd[1] = 0.0;
    }
    double speed = sqrt(c->sd[0] * c->sd[0] + c->sd[1] * c->sd[1]);
    if (speed > 0.0) {
        c->dir[0] = -c->sd[0] / speed;
        c->dir[1] = -c->sd[1] / speed;
    } else if (tangential > 0.0) {
        c->dir[0] = force[0] / tangential;
        c->dir[1] = force[1] / tangential;
    } else {
        c->dir[0] = c->dir[1] = 0.0;
    }
    double y[SLIP_Y], k1[SLIP_Y], k2[SLIP_Y], k3[SLIP_Y], k4[SLIP_Y], tmp[SLIP_Y];
    for (int i = 0; i < 4; ++i) {
        y[i] = state[i];
        y[6 + i] = state[4 + i];
    }
    y[4] = c->s[0];
    y[5] = c->s[1];
    y[10] = c->sd[0];
    y[11] = c->sd[1];
    y[12] = 0.0;
    double h = dt / SLIP_SUBSTEPS;
    int sub = 0, stuck = 0;
    while (sub < SLIP_SUBSTEPS && !stuck) {
        if (slide_derivative(p, y, u, f_body, c->dir, k1) != 0) return -1;
        for (int i = 0; i < SLIP_Y; ++i) tmp[i] = y[i] + 0.5 * h * k1[i];
        if (slide_derivative(p, tmp, u, f_body, c->dir, k2) != 0) return -1;
        for (int i = 0; i < SLIP_Y; ++i) tmp[i] = y[i] + 0.5 * h * k2[i];
        if (slide_derivative(p, tmp, u, f_body, c->dir, k3) != 0) return -1;
        for (int i = 0; i < SLIP_Y; ++i) tmp[i] = y[i] + h * k3[i];
        if (slide_derivative(p, tmp, u, f_body, c->dir, k4) != 0) return -1;
        for (int i = 0; i < SLIP_Y; ++i)
            y[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
        sub += 1;
        speed = sqrt(y[10] * y[10] + y[11] * y[11]);
        if (speed > report->max_slip_speed) report->max_slip_speed = speed;
        if (y[10] * c->dir[0] + y[11] * c->dir[1] >= 0.0) { /* turned past zero: sticks */
            stuck = 1;
            y[10] = y[11] = 0.0;
        } else {
            c->dir[0] = -y[10] / speed; /* Coulomb: against the slip velocity */
            c->dir[1] = -y[11] / speed;
        }
    }
    for (int i = 0; i < 4; ++i) {
        state[i] = y[i];
        state[4 + i] = y[6 + i];
    }
    c->s[0] = y[4];
    c->s[1] = y[5];
    c->sd[0] = y[10];
    c->sd[1] = y[11];
    c->work += y[12];
    c->sliding = !stuck;
    report->slid = 1;
    *covered = sub * h;
    return 1;
}
