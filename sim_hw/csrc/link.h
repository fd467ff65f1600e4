/* A serial link's queues in C (sim_hw/devices/wire.py Link is the Python view over them):
 * the host's stamped bytes on their way in, the device's output with its arrival times,
 * the transmitter's free time and the counters. The same floating-point operations in the
 * same order as the Python model had them (wire.py's docstrings), so times are
 * bit-identical; byte faults are drawn in Python (wire.FaultInjector) and handed over as
 * per-byte gaps. The arrays are the caller's (Python allocates and grows them): nothing
 * here allocates. */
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

typedef struct {
    double baud, byte_time;           /* bit/s; wire.byte_time(baud) */
    link_queue_t rx;                  /* host bytes on their way in, by arrival time */
    double in_end;                    /* arrival of the last byte received (-inf: none) */
    long rx_capacity;                 /* bytes the line holds on their way (RX_LINE_CAPACITY) */
    link_queue_t tx;                  /* device output, arrival times non-decreasing */
    double tx_free;                   /* when the transmitter is free again */
    long long bytes_in, bytes_out, rx_overruns;
} link_t;

/* Link.receive after the faults: items (b[i], gap before it gap[i], or 0.0 with gap NULL),
 * n_data the bytes handed over (before drops and inserts), start the first byte's start.
 * The caller makes room for n_items behind rx.tail. */
void link_receive(link_t *l, const unsigned char *b, const double *gap, long n_items,
                  long n_data, double start);
/* Link.send after the faults: returns tx_free. The caller makes room for n_items. */
double link_send(link_t *l, const unsigned char *b, const double *gap, long n_items,
                 long n_data, double earliest);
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
