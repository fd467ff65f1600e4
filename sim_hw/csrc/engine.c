/* The device engine's advance (engine.h): the clock, the hops, the grid stretches and the
 * GX4's streamed packets. */
#include "engine.h"

#include <float.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

/* Python's min(a, b) and max(a, b) of two floats: the first unless the second is strictly
 * smaller (larger). */
static double py_min(double a, double b) { return b < a ? b : a; }
static double py_max(double a, double b) { return b > a ? b : a; }

/* The largest grid index j with j dt <= t (j dt < t if strict) */
static long long grid_index(double t, double dt, int strict) {
    if (t == INFINITY || !(t / dt < 4.0e18)) return 1LL << 62; /* inf (and NaN, huge) */
    if (!(t / dt > -4.0e18)) return 0;
    long long j = (long long)(t / dt); /* int(): towards zero */
    while ((double)(j + 1) * dt < t || (!strict && (double)(j + 1) * dt == t)) j++;
    while (j > 0 && ((double)j * dt > t || (strict && (double)j * dt == t))) j--;
    return j;
}

/* The GX4's first tick after k at which a packet is due (-1: none) */
long long eng_next_emission(const engine_t *e, long long k) {
    if (!e->streaming || e->n_periods == 0) return -1;
    long long best = -1;
    for (int i = 0; i < e->n_periods; i++) {
        long long n = e->periods[i];
        long long at = (k / n + 1) * n; /* k >= 0: // is / */
        if (best < 0 || at < best) best = at;
    }
    return best;
}

/* The earliest time output can be queued without a new host byte */
static double unasked(const engine_t *e) {
    double t = py_min(py_min(link_next_input_time(e->dxl), link_next_input_time(e->imu_link)),
                      e->t_fault);
    long long k = eng_next_emission(e, e->k);
    if (k >= 0) {
        const link_t *l = e->imu_link;
        t = py_min(t, py_max((double)k * e->dt, l->tx_free) + l->byte_time);
    }
    return t;
}

double eng_quiet_until(const engine_t *e) {
    return py_min(py_min(link_next_output_time(e->dxl), link_next_output_time(e->imu_link)),
                  unasked(e));
}

double eng_next_release_time(const engine_t *e) {
    return py_min(py_min(link_burst_end(e->dxl), link_burst_end(e->imu_link)), unasked(e));
}

double eng_next_output_start(const engine_t *e, double bus_packet_end) {
    double t = py_min(py_min(bus_packet_end, link_next_input_time(e->imu_link)), e->t_fault);
    long long k = eng_next_emission(e, e->k);
    if (k >= 0) t = py_min(t, (double)k * e->dt);
    return t;
}

/* Room for what an iteration may queue: output entries (the arrays are compacted first)
 * and the transmit faults' uniforms */
static int room(link_t *l, long bytes) {
    if (!link_faults_room(&l->tx_faults, bytes)) return 0;
    long need = link_room_needed(bytes);
    if (l->tx.cap - l->tx.tail >= need) return 1;
    link_compact(&l->tx, NULL, NULL, 0);
    return l->tx.cap - l->tx.tail >= need;
}

static int iteration_start(engine_t *e) {
    if (e->noise_at == e->noise_len) return ENG_NOISE;
    if (!room(e->dxl, ENG_ROOM_DXL) || !room(e->imu_link, ENG_ROOM_IMU)) return ENG_ROOM;
    return ENG_DONE;
}

/* The bus's host bytes to the C bus while t < hard and t <= *bound; *result: DXL_DONE or
 * DXL_OUTPUT. Returns ENG_DONE, ENG_ROOM (too little room on the link: Python makes it,
 * the iteration starts again), or ENG_NONFINITE. */
static int take(engine_t *e, double hard, double *bound, int check, int *result) {
    long head = e->dxl->rx.head;
    int rc = dxl_bus_take(e->tab, e->bus, hard, *bound, check,
                          link_next_output_time(e->imu_link), e->grid, e->laws);
    if (e->dxl->rx.head != head) e->t = e->bus->t; /* the last byte taken */
    *bound = e->bus->bound;
    if (rc == DXL_FULL) return ENG_ROOM;
    if (rc == DXL_NONFINITE) return ENG_NONFINITE;
    *result = rc;
    return ENG_DONE;
}

/* The push over the step that starts at t0 (the last one listed wins) */
static void force(const engine_t *e, double t0, double f[3]) {
    f[0] = f[1] = f[2] = 0.0;
    for (int i = 0; i < e->n_push; i++) {
        const double *p = e->push + 5 * i;
        if (p[0] <= t0 && t0 < p[1]) {
            f[0] = p[2];
            f[1] = p[3];
            f[2] = p[4];
        }
    }
}

/* How many grid steps from now run with nothing between them: the first is due; each
 * further one needs its grid point at or before limit, no fault or host byte at or before
 * it, the same push force over it, and no IMU packet due before it */
static long long stretch(const engine_t *e, double limit) {
    long long k = e->k;
    double events = py_min(py_min(e->t_fault, link_next_input_time(e->dxl)),
                           link_next_input_time(e->imu_link));
    long long a = grid_index(limit, e->dt, 0), b = grid_index(events, e->dt, 1);
    long long n = (b < a ? b : a) - k;
    double t0 = (double)k * e->dt;
    double edge = INFINITY;
    for (int i = 0; i < e->n_edge; i++)
        if (e->edge[i] > t0) {
            edge = e->edge[i];
            break;
        }
    long long m = grid_index(edge, e->dt, 1) - k + 1; /* steps starting before the edge */
    if (m < n) n = m;
    long long emit = eng_next_emission(e, k);
    if (emit >= 0 && emit - k < n) n = emit - k;
    return n > 1 ? n : 1;
}

/* big-endian float32 of a double (struct ">f"); 0 if it does not fit */
static int pack_f32(double v, unsigned char *out) {
    if (isfinite(v) && fabs(v) > FLT_MAX) return 0;
    float f = (float)v;
    uint32_t u;
    memcpy(&u, &f, 4);
    out[0] = (unsigned char)(u >> 24);
    out[1] = (unsigned char)(u >> 16);
    out[2] = (unsigned char)(u >> 8);
    out[3] = (unsigned char)u;
    return 1;
}

/* The reading's Euler angles (at 6 and 9 of sim_grid_t.reading, roll, pitch, yaw) */
static int is_euler(int at) { return at == 6 || at == 9; }

/* sensors.remount of one field: a vector read in the other mounting S is Q^T v; Euler
 * angles are those of euler_matrix(rpy) Q (Z-Y-X: R = Rz(yaw) Ry(pitch) Rx(roll),
 * sensors.euler_rpy) */
static void remount(const double q[9], int euler, const double v[3], double out[3]) {
    if (!euler) {
        for (int i = 0; i < 3; i++) out[i] = q[i] * v[0] + q[3 + i] * v[1] + q[6 + i] * v[2];
        return;
    }
    double cr = cos(v[0]), sr = sin(v[0]), cp = cos(v[1]), sp = sin(v[1]);
    double cy = cos(v[2]), sy = sin(v[2]);
    double rx[9] = {1.0, 0.0, 0.0, 0.0, cr, -sr, 0.0, sr, cr};
    double ry[9] = {cp, 0.0, sp, 0.0, 1.0, 0.0, -sp, 0.0, cp};
    double rz[9] = {cy, -sy, 0.0, sy, cy, 0.0, 0.0, 0.0, 1.0};
    double a[9], b[9], r[9];
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) {
            a[3 * i + j] = rz[3 * i] * ry[j] + rz[3 * i + 1] * ry[3 + j] + rz[3 * i + 2] * ry[6 + j];
        }
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            b[3 * i + j] = a[3 * i] * rx[j] + a[3 * i + 1] * rx[3 + j] + a[3 * i + 2] * rx[6 + j];
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            r[3 * i + j] = b[3 * i] * q[j] + b[3 * i + 1] * q[3 + j] + b[3 * i + 2] * q[6 + j];
    double s = r[6] < -1.0 ? -1.0 : r[6] > 1.0 ? 1.0 : r[6];
    out[0] = atan2(r[7], r[8]);
    out[1] = -asin(s);
    out[2] = atan2(r[3], r[0]);
}

/* mip.vector_data_packet of the due fields; its length, 0 if it cannot be built */
static int data_packet(const engine_t *e, int set, const int *desc, const int *at, int valid,
                       const int *due, int n_due, unsigned char *pk) {
    int n = 4;
    double nan3[3] = {NAN, NAN, NAN}; /* the NaN-values fault: np.full(3, np.nan) */
    for (int i = 0; i < n_due; i++) {
        int j = due[i];
        int flen = valid ? 16 : 14;
        if (n - 4 + flen > 255) return 0; /* longer than a payload */
        double turned[3];
        const double *v = e->nan_values ? nan3 : e->grid->reading + at[j];
        if (e->remount && !e->nan_values) {
            remount(e->turn, is_euler(at[j]), v, turned);
            v = turned;
        }
        pk[n] = (unsigned char)flen;
        pk[n + 1] = (unsigned char)desc[j];
        for (int c = 0; c < 3; c++)
            if (!pack_f32(v[c], pk + n + 2 + 4 * c)) return 0;
        if (valid) {
            pk[n + 14] = (unsigned char)(valid >> 8);
            pk[n + 15] = (unsigned char)valid;
        }
        n += flen;
    }
    pk[0] = 0x75;
    pk[1] = 0x65;
    pk[2] = (unsigned char)set;
    pk[3] = (unsigned char)(n - 4);
    unsigned a = 0, b = 0; /* mip.fletcher */
    for (int i = 0; i < n; i++) {
        a = (a + pk[i]) & 0xFF;
        b = (b + a) & 0xFF;
    }
    pk[n] = (unsigned char)a;
    pk[n + 1] = (unsigned char)b;
    return n + 2;
}

/* A streamed packet on the IMU's link, unless the link's backlog is over MAX_BACKLOG_S
 * (an overrun, counted) */
static void emit(engine_t *e, int set, const unsigned char *pk, int n, double t) {
    link_t *l = e->imu_link;
    double backlog = py_max(0.0, l->tx_free - t); /* Link.backlog */
    if (backlog > e->max_backlog) {
        e->overruns++;
        return;
    }
    link_send(l, pk, n, t);
    if (set == e->imu_set)
        e->imu_packets++;
    else
        e->filter_packets++;
}

int eng_send_fields(engine_t *e, int set, const int *desc, const int *at, int n, double t) {
    int due[ENG_FMT_MAX];
    unsigned char pk[272];
    if (n > ENG_FMT_MAX) return -1;
    for (int i = 0; i < n; i++) due[i] = i;
    int valid = set == e->filter_set ? e->filter_valid : 0;
    int len = data_packet(e, set, desc, at, valid, due, n, pk);
    if (!len) return -1;
    long long before = e->overruns;
    emit(e, set, pk, len, t);
    return e->overruns == before;
}

/* The GX4's base-rate tick k: the fields due, packed and sent (the rules and their sources
 * in gx4.py); ENG_PACKET (nothing sent) if a packet cannot be built */
static int gx4_tick(engine_t *e, long long k) {
    double t = (double)k * e->dt;
    int due[ENG_FMT_MAX], n_due = 0, fdue[ENG_FMT_MAX], n_fdue = 0;
    unsigned char pk[2][272];
    int n0 = 0, n1 = 0;
    if (e->imu_stream && e->n_imu) {
        for (int i = 0; i < e->n_imu; i++)
            if (k % e->imu_dec[i] == 0) due[n_due++] = i;
        if (n_due && !(n0 = data_packet(e, e->imu_set, e->imu_desc, e->imu_at, 0, due, n_due,
                                        pk[0])))
            return ENG_PACKET;
    }
    if (e->filter_stream && e->n_filter && k % e->filter_per == 0) {
        for (int i = 0; i < e->n_filter; i++)
            if ((k / e->filter_per) % e->filter_dec[i] == 0) fdue[n_fdue++] = i;
        if (n_fdue && !(n1 = data_packet(e, e->filter_set, e->filter_desc, e->filter_at,
                                         e->filter_valid, fdue, n_fdue, pk[1])))
            return ENG_PACKET;
    }
    if (n0) emit(e, e->imu_set, pk[0], n0, t);
    if (n1) emit(e, e->filter_set, pk[1], n1, t);
    return ENG_DONE;
}

/* n grid steps (a stretch with nothing due between them, see stretch; the caller has
 * checked that noise is left) */
static int steps(engine_t *e, long long n) {
    sim_grid_t *g = e->grid;
    int per_step = g->noise_per_step;
    long left = (e->noise_len - e->noise_at) / per_step;
    if (n > left) n = left;
    for (int i = 0; i < 2; i++) {
        /* the law follows from the control table (dxl_bus.c) */
        dxl_servo_law(e->tab, e->bus, i, &e->laws[i]);
        e->laws[i].cut = 0;
    }
    force(e, (double)e->k * e->dt, e->f_body);
    e->plant->held = (double)e->k * e->dt < e->hold_s; /* the body held before hold_s */
    sim_grid_steps(e->plant, g, e->laws, e->imu, e->f_body, e->noise + e->noise_at, e->dt,
                   (int)n);
    e->noise_at += per_step * (long)n;
    e->k += n;
    for (int i = 0; i < 2; i++) {
        servo_law_t *law = &e->laws[i];
        if (law->cut) {
            law->mode = SERVO_OFF;
            dxl_servo_cut(e->tab, e->bus, i);
        }
    }
    if (eng_next_emission(e, e->k - 1) == e->k) return gx4_tick(e, e->k);
    return ENG_DONE;
}

/* The events at or before limit, in order: the device faults (ENG_FAULT: Python applies
 * them), the bus's host bytes, the IMU's host bytes (ENG_IMU: Python's GX4 reads them). */
static int events_until(engine_t *e, double limit) {
    e->limit = limit;
    if (e->t_fault <= limit) return ENG_FAULT;
    if (link_next_input_time(e->dxl) <= limit) {
        int result;
        int rc = take(e, INFINITY, &limit, 0, &result);
        if (rc) return rc;
    }
    if (link_next_input_time(e->imu_link) <= limit) return ENG_IMU;
    return ENG_DONE;
}

/* advance_until_output's hops to host bytes, one after another, while each next byte comes
 * before the next grid point (g_next) and no later than bound (the first output's arrival,
 * t_max) and no output has arrived: a run of bus bytes with nothing else due before them
 * goes straight to the bus, checking for output after each packet; an IMU byte or a fault
 * first is an event hop. Resumable (e->resume) after a return for Python. */
static int input_hops(engine_t *e) {
    double g_next = e->g_next;
    for (;;) {
        if (e->resume == ENG_R_HOP_EVENTS) { /* the events at t_in, then the hop */
            double t_in = e->hop;
            int rc = events_until(e, t_in);
            if (rc) return rc;
            e->t = t_in;
            double out = py_min(link_next_output_time(e->dxl), link_next_output_time(e->imu_link));
            if (out <= t_in) return ENG_DONE;
            e->bound = py_min(e->bound, out);
            e->resume = ENG_R_HOPS;
        }
        double t_dxl = link_next_input_time(e->dxl), t_imu = link_next_input_time(e->imu_link);
        double t_in = py_min(t_dxl, t_imu);
        if (!(t_in < g_next && t_in <= e->bound)) return ENG_DONE;
        double t_fault = e->t_fault;
        if (!(t_dxl < t_imu && t_dxl < t_fault)) {
            e->hop = t_in;
            e->resume = ENG_R_HOP_EVENTS;
            continue;
        }
        int result = DXL_DONE;
        int rc = take(e, py_min(py_min(g_next, t_imu), t_fault), &e->bound, 1, &result);
        if (rc) return rc;
        if (result == DXL_OUTPUT) return ENG_DONE;
    }
}

/* advance_to's loop (t >= e->t checked by the caller); each iteration can start again
 * after a return for Python (what it did is done and not done twice). */
static int advance(engine_t *e, double t) {
    for (;;) {
        int rc = iteration_start(e);
        if (rc) return rc;
        double g_next = (double)(e->k + 1) * e->dt;
        rc = events_until(e, py_min(t, g_next));
        if (rc) return rc;
        if (g_next > t) break;
        rc = steps(e, stretch(e, t));
        if (rc) return rc;
    }
    e->t = t;
    return ENG_DONE;
}

int eng_advance_to(engine_t *e, double t) {
    e->resume = ENG_R_NONE;
    return advance(e, t);
}

/* The rest of an iteration of advance_until_output from its events (hop, out, g_next
 * saved in e): the events up to hop, the stretch, the time. */
static int until_events(engine_t *e, double t_max) {
    int rc = events_until(e, e->hop);
    if (rc) return rc;
    e->resume = ENG_R_NONE;
    double hop = e->hop;
    if (e->g_next <= hop) {
        rc = steps(e, stretch(e, py_min(e->out, t_max)));
        hop = (double)e->k * e->dt;
    }
    e->t = hop;
    return rc;
}

int eng_until_output(engine_t *e, double t_max) {
    int rc;
    switch (e->resume) {
    case ENG_R_FINAL:
        rc = advance(e, e->target);
        if (rc) return rc;
        e->resume = ENG_R_NONE;
        return ENG_DONE;
    case ENG_R_HOPS:
    case ENG_R_HOP_EVENTS:
        rc = input_hops(e);
        if (rc) return rc;
        e->resume = ENG_R_NONE;
        break;
    case ENG_R_UNTIL:
        rc = until_events(e, t_max);
        if (rc) return rc;
        break;
    default:
        break;
    }
    while (e->t < t_max) {
        rc = iteration_start(e);
        if (rc) return rc;
        double o_dxl = link_next_output_time(e->dxl);
        double o_imu = link_next_output_time(e->imu_link);
        if (o_dxl <= e->t || o_imu <= e->t) { /* output has arrived: to its burst's end */
            double end = -INFINITY;
            int first = 1;
            if (o_dxl <= e->t) {
                end = link_burst_end(e->dxl);
                first = 0;
            }
            if (o_imu <= e->t) {
                double b = link_burst_end(e->imu_link);
                end = first ? b : py_max(end, b);
            }
            e->target = py_min(py_max(end, e->t), t_max);
            e->resume = ENG_R_FINAL;
            rc = advance(e, e->target);
            if (rc) return rc;
            e->resume = ENG_R_NONE;
            return ENG_DONE;
        }
        double out = py_min(o_dxl, o_imu);
        double g_next = (double)(e->k + 1) * e->dt;
        double t_in =
            py_min(link_next_input_time(e->dxl), link_next_input_time(e->imu_link));
        if (t_in < g_next && t_in <= out && t_in <= t_max) {
            e->g_next = g_next;
            e->bound = py_min(out, t_max);
            e->resume = ENG_R_HOPS;
            rc = input_hops(e);
            if (rc) return rc;
            e->resume = ENG_R_NONE;
            continue;
        }
        e->hop = py_min(py_min(py_min(g_next, out), t_in), t_max);
        e->out = out;
        e->g_next = g_next;
        e->resume = ENG_R_UNTIL;
        rc = until_events(e, t_max);
        if (rc) return rc;
    }
    return ENG_DONE;
}
