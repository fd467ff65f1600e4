/* Integrator and linear algebra around the generated dynamics (plant_generated.c). */
#include <math.h>
#include <stddef.h>

#include "plant.h"

/* Solve M x = b for symmetric positive definite M (4x4) by Cholesky. */
static int solve_spd4(const double M[16], const double b[4], double x[4]) {
    double L[16] = {0};
    for (int i = 0; i < 4; ++i) {
        for (int j = 0; j <= i; ++j) {
            double sum = M[4 * i + j];
            for (int k = 0; k < j; ++k) sum -= L[4 * i + k] * L[4 * j + k];
            if (i == j) {
                if (!(sum > 0.0)) return -1;
                L[4 * i + i] = sqrt(sum);
            } else {
                L[4 * i + j] = sum / L[4 * j + j];
            }
        }
    }
    double y[4];
    for (int i = 0; i < 4; ++i) {
        double sum = b[i];
        for (int k = 0; k < i; ++k) sum -= L[4 * i + k] * y[k];
        y[i] = sum / L[4 * i + i];
    }
    for (int i = 3; i >= 0; --i) {
        double sum = y[i];
        for (int k = i + 1; k < 4; ++k) sum -= L[4 * k + i] * x[k];
        x[i] = sum / L[4 * i + i];
    }
    return 0;
}

int plant_accelerations(const plant_params_t *p, const double state[8], const double u[2],
                        const double f_body[3], double qdd[4]) {
    double M[16], rhs[4];
    plant_mass_matrix(p, state, M);
    plant_rhs(p, state, state + 4, u, f_body, rhs);
    return solve_spd4(M, rhs, qdd);
}

static int derivative(const plant_params_t *p, const double s[8], const double u[2],
                      const double f_body[3], double ds[8], plant_report_t *report) {
    double qdd[4];
    if (plant_accelerations(p, s, u, f_body, qdd) != 0) return -1;
    for (int i = 0; i < 4; ++i) {
        ds[i] = s[4 + i];
        ds[4 + i] = qdd[i];
    }
    if (report != NULL) {
        double force[3];
        plant_contact_force(p, s, s + 4, qdd, f_body, force);
        double tangential = sqrt(force[0] * force[0] + force[1] * force[1]);
        if (force[2] < report->min_normal_force) report->min_normal_force = force[2];
        double ratio = force[2] > 0.0 ? tangential / force[2] : INFINITY;
        if (ratio > report->max_friction_ratio) report->max_friction_ratio = ratio;
    }
    return 0;
}

int plant_rk4(const plant_params_t *p, double state[8], const double u[2],
              const double f_body[3], double dt, int nsteps, plant_report_t *report) {
    if (report != NULL) {
        report->min_normal_force = INFINITY;
        report->max_friction_ratio = 0.0;
        report->steps = 0;
        report->singular = 0;
    }
    double k1[8], k2[8], k3[8], k4[8], tmp[8];
    for (int step = 0; step < nsteps; ++step) {
        /* The contact is checked at the start of each step (k1). */
        if (derivative(p, state, u, f_body, k1, report) != 0) goto singular;
        for (int i = 0; i < 8; ++i) tmp[i] = state[i] + 0.5 * dt * k1[i];
        if (derivative(p, tmp, u, f_body, k2, NULL) != 0) goto singular;
        for (int i = 0; i < 8; ++i) tmp[i] = state[i] + 0.5 * dt * k2[i];
        if (derivative(p, tmp, u, f_body, k3, NULL) != 0) goto singular;
        for (int i = 0; i < 8; ++i) tmp[i] = state[i] + dt * k3[i];
        if (derivative(p, tmp, u, f_body, k4, NULL) != 0) goto singular;
        for (int i = 0; i < 8; ++i)
            state[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
        if (report != NULL) report->steps += 1;
    }
    return 0;
singular:
    if (report != NULL) report->singular = 1;
    return -1;
}
