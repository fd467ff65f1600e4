/* The 3DM-GX4-25's data-sheet errors (imu_error.h). Every expression follows
 * sim_hw/devices/sensors.py operation by operation, so the C grid step and the Python reference
 * give the same numbers. */
#include <math.h>

#include "imu_error.h"

#define IMU_PI 3.14159265358979323846 /* math.pi */

double imu_wrap_angle(double a) {
    double w = 2.0 * IMU_PI;
    double m = fmod(a + IMU_PI, w);
    if (m != 0.0) {
        if (m < 0.0) m += w;
    } else {
        m = 0.0;
    }
    return m - IMU_PI;
}

void imu_bias_step(imu_model_t *m, const double w[6], double total[6]) {
    for (int i = 0; i < 6; ++i) {
        m->in_run[i] = m->bias_decay * m->in_run[i] + m->bias_drive[i / 3] * w[i];
        total[i] = m->turn_on[i] + m->in_run[i];
    }
}

void imu_tilt_from_accel(const double f[3], double tilt[2]) {
    double fx = f[0], fy = f[1], fz = f[2];
    tilt[0] = atan2(-fy, -fz);
    tilt[1] = atan2(fx, sqrt(fy * fy + fz * fz));
}

void imu_tilt_step(double est[2], const double gyro[3], const double acc_tilt[2], double dt,
                   double k) {
    double phi = est[0], th = est[1];
    double p = gyro[0], q = gyro[1], r = gyro[2];
    double sp = sin(phi), cp = cos(phi);
    double d_phi = p + tan(th) * (q * sp + r * cp);
    double d_th = q * cp - r * sp;
    double phi_p = phi + dt * d_phi;
    double th_p = th + dt * d_th;
    est[0] = imu_wrap_angle(phi_p + k * imu_wrap_angle(acc_tilt[0] - phi_p));
    est[1] = th_p + k * (acc_tilt[1] - th_p);
}

/* A still IMU's gyro (plant.h). */
void imu_gyro_record(imu_model_t *m, const double *noise, int nsteps, double *out) {
    double total[6];
    for (int k = 0; k < nsteps; ++k) {
        const double *z = noise + 9 * k;
        for (int i = 0; i < 3; ++i) total[i] = 0.0;
        if (m->bias_on) imu_bias_step(m, z + 3, total);
        for (int i = 0; i < 3; ++i) {
            double gyro = 0.0 + m->gyro_bias[i];
            if (m->bias_on) gyro = gyro + total[i];
            out[3 * k + i] = gyro + m->gyro_noise * z[i];
        }
    }
}
