/* See runner.h. */
#include "runner.h"

#include "board/hal.h"
#include "board/host/hal_host.h"

uint8_t omb_host_instant(app_t *app, uint32_t t_us, const uint8_t *dxl, uint16_t n_dxl,
                         const uint8_t *imu, uint16_t n_imu, uint8_t ticks,
                         const uint8_t *pc, uint16_t n_pc, uint8_t max_polls,
                         uint8_t *out, uint16_t *n_out) {
    static const uint8_t ports[3] = {HAL_PORT_TELEMETRY, HAL_PORT_DXL, HAL_PORT_IMU};
    uint8_t k = 0;
    uint8_t j;
    if (n_dxl != 0u) (void)hal_host_rx_push(HAL_PORT_DXL, dxl, n_dxl);
    if (n_imu != 0u) (void)hal_host_rx_push(HAL_PORT_IMU, imu, n_imu);
    hal_host_set_micros(t_us);
    if (ticks != 0u) hal_host_add_ticks(ticks);
    if (n_pc != 0u) (void)hal_host_rx_push(HAL_PORT_TELEMETRY, pc, n_pc);
    while (k < max_polls) {
        uint32_t before_dxl = app->dxl.n_bytes;
        uint32_t before_mip = app->mip.n_bytes;
        app_poll(app);
        k++;
        if (app->dxl.n_bytes == before_dxl && app->mip.n_bytes == before_mip) break;
    }
    /* a ring holds at most HAL_HOST_BUFFER bytes: one pop of that many empties it */
    for (j = 0; j < 3u; j++) {
        n_out[j] = hal_host_tx_pop(ports[j], out + (uint16_t)(j * HAL_HOST_BUFFER),
                                   HAL_HOST_BUFFER);
    }
    return k;
}
