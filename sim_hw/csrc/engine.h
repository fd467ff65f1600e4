/* The device engine's advance: sim_hw/devices/engine.py's Engine.advance_until_output and
 * advance_to (the hops to host bytes, the grid stretches, the events), and the GX4's
 * streamed data packets, on the links' queues (link.h), the bus (dxl_bus.h) and the grid
 * (plant.h). The one implementation of the engine's clock: Python configures it and
 * serves what stays in Python, which the C asks for by returning a code (ENG_*) and then
 * goes on where it stopped when called again (e->resume): a new block of sensor noise or
 * of fault uniforms, more room in a link's arrays, the device faults due (their table is
 * Python's), the IMU's host bytes (the GX4's command parser, sim_hw/devices/gx4.py). */
#ifndef OMBURO_ENGINE_H
#define OMBURO_ENGINE_H

#include "dxl_bus.h"
#include "link.h"
#include "plant.h"

// @cffi-begin
#define ENG_FMT_MAX 128 /* entries of a message format the C streams (a MIP field holds 84) */
/* Free output room (bytes) an iteration starts with: one staged hand-over of the C bus
 * (DXL_OUT_MAX) twice over on the bus's link; two data packets (<= 261 bytes each) on
 * the IMU's. */
#define ENG_ROOM_DXL 32768
#define ENG_ROOM_IMU 1024

/* What the C asks Python for; after it, the same call again goes on. */
enum {
    ENG_DONE = 0,
    ENG_NOISE = 3,    /* a new block of sensor noise */
    ENG_ROOM = 4,     /* more output room in the links' arrays, fault uniforms */
    ENG_PACKET = 5,   /* a streamed packet cannot be built (a value beyond float32, a
                         payload over 255 bytes): the run cannot go on */
    ENG_FAULT = 6,    /* Python applies the device faults due at or before limit */
    ENG_IMU = 7,      /* Python's GX4 reads the IMU's host bytes at or before limit */
    ENG_NONFINITE = 8 /* a servo's measured value is not finite: the run cannot go on */
};
/* Where a call of eng_until_output goes on */
enum { ENG_R_NONE = 0, ENG_R_FINAL = 1, ENG_R_HOPS = 2, ENG_R_HOP_EVENTS = 3, ENG_R_UNTIL = 4 };

typedef struct {
    /* the grid (Engine._steps) */
    plant_params_t *plant;    /* its held flag follows hold_s (Engine._hold) */
    sim_grid_t *grid;
    servo_law_t *laws;        /* [2] */
    imu_model_t *imu;
    double *f_body;           /* [3] */
    double dt;
    long long k;              /* grid index: plant time k dt */
    double t;                 /* simulated time */
    /* the C bus and the links */
    const dxl_table_t *tab;
    dxl_bus_t *bus;
    link_t *dxl, *imu_link;
    /* the sensor noise block drawn in Python (noise_per_step normals a step) */
    const double *noise;
    long noise_len, noise_at;
    /* pushes: t, end, fx, fy, fz each, in the configuration's order; their edges sorted */
    int n_push, n_edge;
    const double *push, *edge;
    double t_fault;           /* the next device fault's time (inf: none) */
    double hold_s;            /* EngineConfig.hold_s: the body is held until then */
    /* the GX4's streaming with its present settings (gx4.Gx4) */
    int streaming;            /* not idle, muted or stopped */
    int imu_stream, filter_stream, nan_values;
    int remount;              /* 1: the IMU is mounted otherwise than the default */
    double turn[9];           /* then sensors.mounting_turn, Q = R_S0,S row by row */
    int filter_per;           /* IMU_BASE_RATE_HZ // FILTER_BASE_RATE_HZ */
    int imu_set, filter_set;  /* 0x80, 0x82 */
    int n_imu, n_filter;      /* the message formats: descriptor, decimation, the reading's */
    int imu_desc[ENG_FMT_MAX], imu_dec[ENG_FMT_MAX], imu_at[ENG_FMT_MAX]; /* offset */
    int filter_desc[ENG_FMT_MAX], filter_dec[ENG_FMT_MAX], filter_at[ENG_FMT_MAX];
    int filter_valid;         /* the 0x82 fields' valid flag */
    int n_periods;
    long long periods[2 * ENG_FMT_MAX]; /* the packet periods in ticks, sorted, distinct */
    double max_backlog;       /* MAX_BACKLOG_S */
    long long imu_packets, filter_packets, overruns; /* Gx4Stats, added since the last sync */
    double limit;             /* out, with ENG_FAULT and ENG_IMU: up to when */
    /* eng_until_output's place (ENG_R_*) and the iteration's hop (or an event hop's
     * time), first output, next grid point, bound of the input hops, final target */
    int resume;
    double hop, out, g_next, bound, target;
} engine_t;

int eng_until_output(engine_t *e, double t_max);
int eng_advance_to(engine_t *e, double t);
/* Engine.quiet_until, next_release_time, next_output_start, the GX4's next packet tick
 * after k (-1: none) */
double eng_quiet_until(const engine_t *e);
double eng_next_release_time(const engine_t *e);
double eng_next_output_start(const engine_t *e, double bus_packet_end);
long long eng_next_emission(const engine_t *e, long long k);
/* A data packet of set (0x80, 0x82) with these fields (descriptors, their offsets in the
 * grid's reading) of the present reading, sent at t as a streamed one is (a poll's reply,
 * gx4.py): 1 sent, 0 dropped (the link's backlog), -1 it cannot be built. */
int eng_send_fields(engine_t *e, int set, const int *desc, const int *at, int n, double t);
// @cffi-end

#endif
