/* A serial link's queues (link.h): sim_hw/devices/wire.py Link's arithmetic, step by step. */
#include "link.h"

#include <math.h>
#include <string.h>

void link_receive(link_t *l, const unsigned char *b, const double *gap, long n_items,
                  long n_data, double start) {
    double bt = l->byte_time;
    double idle_end = start + (double)n_items * bt; /* start + n * bt */
    long waiting = 0; /* queued bytes due after idle_end: they wait for the line */
    for (long i = l->in_tail - 1; i >= l->in_head; i--) {
        if (l->in_t[i] <= idle_end || waiting >= l->rx_capacity) break;
        waiting++;
    }
    double t = l->in_end > start ? l->in_end : start; /* max(start, _in_end) */
    long kept = 0;
    for (long i = 0; i < n_items; i++) {
        double t_b = t + ((gap ? gap[i] : 0.0) + bt); /* t + (gap + bt) */
        if (t_b > idle_end) {
            if (waiting >= l->rx_capacity) break; /* the line is full: the rest is lost */
            waiting++;
        }
        t = t_b;
        l->in_t[l->in_tail] = t;
        l->in_b[l->in_tail] = b[i];
        l->in_tail++;
        kept++;
    }
    l->rx_overruns += n_items - kept;
    if (kept) l->in_end = t;
    l->bytes_in += n_data;
}

double link_send(link_t *l, const unsigned char *b, const double *gap, long n_items,
                 long n_data, double earliest) {
    double bt = l->byte_time;
    double t0 = l->tx_free > earliest ? l->tx_free : earliest; /* max(earliest, tx_free) */
    double t = t0;
    for (long i = 0; i < n_items; i++) {
        t += (gap ? gap[i] : 0.0) + bt; /* t += gap + bt (0.0 + bt without faults) */
        l->out_t[l->out_tail] = t;
        l->out_b[l->out_tail] = b[i];
        l->out_tail++;
    }
    double busy = t0 + (double)n_data * bt;
    l->tx_free = busy > t ? busy : t; /* max(t, t0 + len(data) * bt) */
    l->bytes_out += n_data;
    return l->tx_free;
}

void link_append(link_t *l, const double *t, const unsigned char *b, long n) {
    memcpy(l->out_t + l->out_tail, t, (size_t)n * sizeof *t);
    memcpy(l->out_b + l->out_tail, b, (size_t)n);
    l->out_tail += n;
    l->bytes_out += n;
}

double link_next_input_time(const link_t *l) {
    return l->in_head < l->in_tail ? l->in_t[l->in_head] : INFINITY;
}

double link_next_output_time(const link_t *l) {
    return l->out_head < l->out_tail ? l->out_t[l->out_head] : INFINITY;
}

double link_burst_end(const link_t *l) {
    if (l->out_head >= l->out_tail) return INFINITY;
    double limit = 1.5 * l->byte_time;
    double end = l->out_t[l->out_head];
    for (long i = l->out_head; i < l->out_tail; i++) {
        if (l->out_t[i] - end > limit) break;
        end = l->out_t[i];
    }
    return end;
}

long link_arrived(const link_t *l, double until) {
    long lo = l->out_head, hi = l->out_tail; /* bisect.bisect_right(times, until, h) */
    while (lo < hi) {
        long mid = lo + (hi - lo) / 2;
        if (until < l->out_t[mid])
            hi = mid;
        else
            lo = mid + 1;
    }
    return lo - l->out_head;
}

void link_consume(link_t *l, long n) {
    l->out_head += n;
    if (l->out_head == l->out_tail) l->out_head = l->out_tail = 0;
}

void link_compact_in(link_t *l, double *t, unsigned char *b, long cap) {
    long n = l->in_tail - l->in_head;
    double *to_t = t ? t : l->in_t;
    unsigned char *to_b = b ? b : l->in_b;
    memmove(to_t, l->in_t + l->in_head, (size_t)n * sizeof *to_t);
    memmove(to_b, l->in_b + l->in_head, (size_t)n);
    if (t) {
        l->in_t = t;
        l->in_b = b;
        l->in_cap = cap;
    }
    l->in_head = 0;
    l->in_tail = n;
}

void link_compact_out(link_t *l, double *t, unsigned char *b, long cap) {
    long n = l->out_tail - l->out_head;
    double *to_t = t ? t : l->out_t;
    unsigned char *to_b = b ? b : l->out_b;
    memmove(to_t, l->out_t + l->out_head, (size_t)n * sizeof *to_t);
    memmove(to_b, l->out_b + l->out_head, (size_t)n);
    if (t) {
        l->out_t = t;
        l->out_b = b;
        l->out_cap = cap;
    }
    l->out_head = 0;
    l->out_tail = n;
}
