/* The servo's drive train and its position law (drivetrain.c), called by the grid step
 * (plant.c) on servo_law_t (servo_law.h). Calls go one way: plant.c -> drivetrain.c. Not in
 * the cffi cdef (sim_hw/ffi/plant_build.py, CDEF_HEADERS): Python reaches the drive train
 * through plant.h's sim_servo_step, as the grid step does. */
#ifndef OMBURO_DRIVETRAIN_H
#define OMBURO_DRIVETRAIN_H

#include "servo_law.h"

/* The servo's drive train (servo_law_t's drive fields). drive_torque
 * returns the motor torque and puts the torque the load receives in *out; err is the
 * position error (rad) in SERVO_POSITION. drive_battery sets both servos' voltage. */
double drive_torque(servo_law_t *s, double beta, double omega, double err, double dt,
                    double *out);
void drive_battery(servo_law_t servo[2]);
/* SERVO_POSITION's PD stand-in (an assumed law: sim_hw/devices/mx64_bus.py), for the ideal
 * servo and the drive train's. */
double position_pd(const servo_law_t *s, double err, double omega);

#endif
