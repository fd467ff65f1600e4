/* Host timing loop for the core step (tests/bench/bench_core.py): ns per omb_core_step. */
#define _POSIX_C_SOURCE 199309L
#include <stdint.h>
#include <stdio.h>
#include <time.h>

#include "core/controller.h"

int main(void)
{
    static omb_core_t core;
    omb_output_t out;
    struct timespec t0;
    struct timespec t1;
    uint32_t i;
    uint32_t n = 2000000u;
    uint32_t sink = 0;
    omb_core_init(&core);
    omb_core_arm(&core);
    clock_gettime(CLOCK_MONOTONIC, &t0);
    for (i = 0; i < n; i++) {
        int16_t th = (int16_t)((i & 255u) - 128);
        omb_core_step_raw(&core, th, (int16_t)-th, 3, -2, (uint16_t)(i & 4095u),
                          (uint16_t)((i * 3u) & 4095u), 5, 0x405, 3, &out);
        sink += out.goal_torque[0];
    }
    clock_gettime(CLOCK_MONOTONIC, &t1);
    printf("%.2f %u\n",
           ((double)(t1.tv_sec - t0.tv_sec) * 1e9 + (double)(t1.tv_nsec - t0.tv_nsec)) / n,
           (unsigned)sink);
    return 0;
}
