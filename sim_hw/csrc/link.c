/* A serial link's queues (link.h): sim_hw/devices/wire.py Link's arithmetic, step by step. */
#include "link.h"

#include <math.h>
#include <string.h>

long link_room_needed(long n) { return 2 * n; }

int link_faults_room(const link_faults_t *f, long n) {
    return !f->active || f->u_len - f->u_at >= LINK_FAULT_DRAWS * n;
}

/* One byte through the faults (wire.py ByteFaults): the items that go on (0, 1 or 2),
 * each a byte and the extra gap before it. A delayed byte waits delay_s; an inserted
 * random byte comes before it (and takes the gap); a dropped byte is gone; a corrupted one
 * has one random bit flipped. With count_only nothing is taken or counted. */
static int fault_items(link_faults_t *f, unsigned char b, unsigned char out_b[2],
                       double out_gap[2], int count_only) {
    if (!f->active) {
        out_b[0] = b;
        out_gap[0] = 0.0;
        return 1;
    }
    const double *u = f->u + f->u_at;
    int n = 0;
    double gap = 0.0;
    if (u[3] < f->delay) {
        gap = f->delay_s;
        if (!count_only) f->counts[3]++;
    }
    if (u[2] < f->insert) {
        out_b[n] = (unsigned char)(u[4] * 256.0);
        out_gap[n++] = gap;
        gap = 0.0;
        if (!count_only) f->counts[2]++;
    }
    if (!count_only) f->u_at += LINK_FAULT_DRAWS;
    if (u[1] < f->drop) {
        if (!count_only) f->counts[1]++;
        return n;
    }
    if (u[0] < f->corrupt) {
        b ^= (unsigned char)(1u << (int)(u[5] * 8.0));
        if (!count_only) f->counts[0]++;
    }
    out_b[n] = b;
    out_gap[n++] = gap;
    return n;
}

void link_receive(link_t *l, const unsigned char *b, long n, double start, double end) {
    double bt = l->byte_time;
    long n_items = n;
    if (l->rx_faults.active) { /* the items after drops and inserts */
        link_faults_t peek = l->rx_faults;
        unsigned char ib[2];
        double ig[2];
        n_items = 0;
        for (long i = 0; i < n; i++) {
            n_items += fault_items(&peek, b[i], ib, ig, 1);
            peek.u_at += LINK_FAULT_DRAWS;
        }
    }
    if (isnan(start)) start = end - (double)n_items * bt;
    double idle_end = start + (double)n_items * bt; /* start + n * bt */
    long waiting = 0; /* queued bytes due after idle_end: they wait for the line */
    for (long i = l->rx.tail - 1; i >= l->rx.head; i--) {
        if (l->rx.t[i] <= idle_end || waiting >= l->rx_capacity) break;
        waiting++;
    }
    double t = l->in_end > start ? l->in_end : start; /* max(start, _in_end) */
    long kept = 0, lost = 0;
    for (long i = 0; i < n; i++) {
        unsigned char ib[2];
        double ig[2];
        int m = fault_items(&l->rx_faults, b[i], ib, ig, 0);
        for (int j = 0; j < m; j++) {
            double t_b = t + (ig[j] + bt); /* t + (gap + bt) */
            if (lost || (t_b > idle_end && waiting >= l->rx_capacity)) {
                lost++; /* the line is full: the rest is lost */
                continue;
            }
            if (t_b > idle_end) waiting++;
            t = t_b;
            l->rx.t[l->rx.tail] = t;
            l->rx.b[l->rx.tail] = ib[j];
            l->rx.tail++;
            kept++;
        }
    }
    l->rx_overruns += lost;
    if (kept) l->in_end = t;
    l->bytes_in += n;
}

double link_send(link_t *l, const unsigned char *b, long n, double earliest) {
    double bt = l->byte_time;
    double t0 = l->tx_free > earliest ? l->tx_free : earliest; /* max(earliest, tx_free) */
    double t = t0;
    for (long i = 0; i < n; i++) {
        unsigned char ob[2];
        double og[2];
        int m = fault_items(&l->tx_faults, b[i], ob, og, 0);
        for (int j = 0; j < m; j++) {
            t += og[j] + bt; /* t += gap + bt (0.0 + bt without faults) */
            l->tx.t[l->tx.tail] = t;
            l->tx.b[l->tx.tail] = ob[j];
            l->tx.tail++;
        }
    }
    double busy = t0 + (double)n * bt;
    l->tx_free = busy > t ? busy : t; /* max(t, t0 + len(data) * bt) */
    l->bytes_out += n;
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
