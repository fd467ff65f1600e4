/* A serial link's queues in C (sim_hw/devices/wire.py Link is the Python view over them):
 * the host's stamped bytes on their way in, the device's output with its arrival times,
 * the transmitter's free time and the counters. The same floating-point operations in the
 * same order as the Python model had them (wire.py's docstrings), so times are
 * bit-identical. Byte faults are applied here, on both directions (link_faults_t), from
 * uniform numbers the caller draws in blocks from the link's seeded generator (wire.py
 * ByteFaults): every byte takes LINK_FAULT_DRAWS of them, whatever happens to it, so a run
 * does not depend on how the bytes are sliced. The arrays are the caller's (Python
 * allocates and grows them): nothing here allocates. */
#ifndef OMBURO_LINK_H
#define OMBURO_LINK_H

// @cffi-begin
/* One direction's bytes with their arrival times, live from head to tail of the caller's
 * arrays of cap entries. */
typedef struct {
    double *t;
    unsigned char *b;
    long cap, head, tail;
} link_queue_t;

/* Uniforms a byte takes, in order: corrupt, drop, insert, delay (each a rate's draw), the
 * inserted byte's value, the corrupted bit. */
#define LINK_FAULT_DRAWS 6

/* One direction's byte faults (wire.py ByteFaults): per-byte rates, the delay's gap, the
 * block of uniforms (u[at..len)) and what was done (corrupt, drop, insert, delay). */
typedef struct {
    int active;                       /* any rate > 0 */
    double corrupt, drop, insert, delay, delay_s;
    const double *u;
    long u_len, u_at;
    long long counts[4];
} link_faults_t;

typedef struct {
    double baud, byte_time;           /* bit/s; wire.byte_time(baud) */
    link_queue_t rx;                  /* host bytes on their way in, by arrival time */
    double in_end;                    /* arrival of the last byte received (-inf: none) */
    long rx_capacity;                 /* bytes the line holds on their way (RX_LINE_CAPACITY) */
    link_queue_t tx;                  /* device output, arrival times non-decreasing */
    double tx_free;                   /* when the transmitter is free again */
    long long bytes_in, bytes_out, rx_overruns;
    link_faults_t rx_faults, tx_faults;
} link_t;

/* Room a call of n bytes needs: entries behind the queue's tail (an insert doubles a byte)
 * and uniforms left in the direction's block (none without faults). */
long link_room_needed(long n);
int link_faults_room(const link_faults_t *f, long n);
/* Link.receive: n host bytes through the rx faults, the first starting at start, or (start
 * NaN) the last arriving at end on an idle line. The caller makes room
 * (link_room_needed, link_faults_room). */
void link_receive(link_t *l, const unsigned char *b, long n, double start, double end);
/* Link.send: n output bytes to start no earlier than earliest, through the tx faults;
 * returns tx_free. The caller makes room. */
double link_send(link_t *l, const unsigned char *b, long n, double earliest);
/* Append n output bytes already stamped (the C bus's staged output). */
void link_append(link_t *l, const double *t, const unsigned char *b, long n);
double link_next_input_time(const link_t *l);
double link_next_output_time(const link_t *l);
double link_burst_end(const link_t *l);
/* Link.take_output: how many output bytes from tx.head have arrived by until (bisect
 * right); link_consume then drops them (and rewinds an emptied queue). */
long link_arrived(const link_t *l, double until);
void link_consume(link_t *l, long n);
/* Move a queue's live bytes to the start of its arrays, or to new ones (t, b of cap
 * entries) if given. */
void link_compact(link_queue_t *q, double *t, unsigned char *b, long cap);
// @cffi-end

#endif
