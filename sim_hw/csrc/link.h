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
typedef struct {
    double baud, byte_time;           /* bit/s; wire.byte_time(baud) */
    double *in_t;                     /* host bytes: arrival times ... */
    unsigned char *in_b;              /* ... and bytes, live from in_head to in_tail */
    long in_cap, in_head, in_tail;
    double in_end;                    /* arrival of the last byte received (-inf: none) */
    long rx_capacity;                 /* bytes the line holds on their way (RX_LINE_CAPACITY) */
    double *out_t;                    /* device output: arrival times (non-decreasing) ... */
    unsigned char *out_b;             /* ... and bytes, live from out_head to out_tail */
    long out_cap, out_head, out_tail;
    double tx_free;                   /* when the transmitter is free again */
    long long bytes_in, bytes_out, rx_overruns;
} link_t;

/* Link.receive after the faults: items (b[i], gap before it gap[i], or 0.0 with gap NULL),
 * n_data the bytes handed over (before drops and inserts), start the first byte's start.
 * The caller makes room for n_items behind in_tail. */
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
/* Link.take_output: how many output bytes from out_head have arrived by until (bisect
 * right); link_consume then drops them (and rewinds an emptied queue). */
long link_arrived(const link_t *l, double until);
void link_consume(link_t *l, long n);
/* Move the live input (output) to the start of the arrays; then to new ones if given. */
void link_compact_in(link_t *l, double *t, unsigned char *b, long cap);
void link_compact_out(link_t *l, double *t, unsigned char *b, long cap);
// @cffi-end

#endif
