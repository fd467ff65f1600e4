/* A serial link's queues (link.h): sim_hw/devices/wire.py Link's arithmetic, step by step. */
#include "link.h"

#include <math.h>
#include <string.h>

void link_receive(link_t *l, const unsigned char *b, const double *gap, long n_items,
                  long n_data, double start) {
    double bt = l->byte_time;
    double idle_end = start + (double)n_items * bt; /* start + n * bt */
    long waiting = 0; /* queued bytes due after idle_end: they wait for the line */
    for (long i = l->rx.tail - 1; i >= l->rx.head; i--) {
        if (l->rx.t[i] <= idle_end || waiting >= l->rx_capacity) break;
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
        l->rx.t[l->rx.tail] = t;
        l->rx.b[l->rx.tail] = b[i];
        l->rx.tail++;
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
        l->tx.t[l->tx.tail] = t;
        l->tx.b[l->tx.tail] = b[i];
        l->tx.tail++;
    }
    double busy = t0 + (double)n_data * bt;
    l->tx_free = busy > t ? busy : t; /* max(t, t0 + len(data) * bt) */
    l->bytes_out += n_data;
    return l->tx_free;
}

void link_append(link_t *l, const double *t, const unsigned char *b, long n) {
    memcpy(l->tx.t + l->tx.tail, t, (size_t)n * sizeof *t);
    memcpy(l->tx.b + l->tx.tail, b, (size_t)n);
    l->tx.tail += n;
    l->bytes_out += n;
}

double link_next_input_time(const link_t *l) {
    return l->rx.head < l->rx.tail ? l->rx.t[l->rx.head] : INFINITY;
}

double link_next_output_time(const link_t *l) {
    return l->tx.head < l->tx.tail ? l->tx.t[l->tx.head] : INFINITY;
}

double link_burst_end(const link_t *l) {
    if (l->tx.head >= l->tx.tail) return INFINITY;
    double limit = 1.5 * l->byte_time;
    double end = l->tx.t[l->tx.head];
    for (long i = l->tx.head; i < l->tx.tail; i++) {
        if (l->tx.t[i] - end > limit) break;
        end = l->tx.t[i];
    }
    return end;
}

long link_arrived(const link_t *l, double until) {
    long lo = l->tx.head, hi = l->tx.tail; /* bisect.bisect_right(times, until, h) */
    while (lo < hi) {
        long mid = lo + (hi - lo) / 2;
        if (until < l->tx.t[mid])
            hi = mid;
        else
            lo = mid + 1;
    }
    return lo - l->tx.head;
}

void link_consume(link_t *l, long n) {
    l->tx.head += n;
    if (l->tx.head == l->tx.tail) l->tx.head = l->tx.tail = 0;
}

void link_compact(link_queue_t *q, double *t, unsigned char *b, long cap) {
    long n = q->tail - q->head;
    double *to_t = t ? t : q->t;
    unsigned char *to_b = b ? b : q->b;
    memmove(to_t, q->t + q->head, (size_t)n * sizeof *to_t);
    memmove(to_b, q->b + q->head, (size_t)n);
    if (t) {
        q->t = t;
        q->b = b;
        q->cap = cap;
    }
    q->head = 0;
    q->tail = n;
}
