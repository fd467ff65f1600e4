/* OmBURo plant: the nonlinear dynamics of eq. (3), generated from the symbolic derivation
 * (plant_generated.c), and a fixed-step RK4 integrator over them (plant.c).
 *
 * State (8 doubles): q = [theta1, theta2, phi1, phi2] (rad), then qd (rad/s).
 * theta1 pitch, theta2 roll (body relative to the ground normal), phi1/phi2 wheel/roller
 * angle relative to the body. Inputs: u = [u1, u2] generalized forces at phi (N m),
 * f_body: a force on the body's centre of mass in the ground frame (N).
 */
#ifndef OMBURO_PLANT_H
#define OMBURO_PLANT_H

// @cffi-begin
typedef struct {
    double R, r, l, m_w, m_b, I_wx, I_wy, I_wz, I_bx, I_by, I_bz, I_rx;
    double mu_g, mu_1, mu_2, g;
    double gamma; /* slope of the ground (rad) */
    double beta;  /* azimuth of the downhill direction from the robot's X axis (rad) */
} plant_params_t;

/* What an integration step saw at the contact (checked at every internal step). */
typedef struct {
    double min_normal_force;   /* N; below zero the wheel would lift off */
    double max_friction_ratio; /* |tangential| / normal; above mu_s the wheel would slip */
    int steps;
    int singular;              /* 1 if M(q) was not positive definite (never expected) */
} plant_report_t;

void plant_mass_matrix(const plant_params_t *p, const double q[4], double M[16]);
void plant_rhs(const plant_params_t *p, const double q[4], const double qd[4],
               const double u[2], const double f_body[3], double rhs[4]);
void plant_rhs_jacobian(const plant_params_t *p, const double q[4], const double qd[4],
                        const double u[2], const double f_body[3], double d_q[16],
                        double d_qd[16], double d_u[8]);
void plant_energy(const plant_params_t *p, const double q[4], const double qd[4],
                  double *energy);
void plant_contact_force(const plant_params_t *p, const double q[4], const double qd[4],
                         const double qdd[4], const double f_body[3], double out[3]);
void plant_positions(const plant_params_t *p, const double q[4], double roller[3],
                     double wheel[3], double body[3]);

/* qdd = M(q)^-1 rhs. Returns 0, or -1 if M is not positive definite. */
int plant_accelerations(const plant_params_t *p, const double state[8], const double u[2],
                        const double f_body[3], double qdd[4]);

/* Advance the state by nsteps classic RK4 steps of dt with u and f_body held (zero-order
 * hold, as the controller's output is). Fills report (may be NULL). Returns 0 or -1. */
int plant_rk4(const plant_params_t *p, double state[8], const double u[2],
              const double f_body[3], double dt, int nsteps, plant_report_t *report);
// @cffi-end

#endif
