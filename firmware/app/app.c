/* The application: boot state machines, the 125 Hz cycle, faults, telemetry (app.h). */
#include "app/app.h"

#include <string.h>

#include "options.h"
#include "app/params.h"
#include "app/telemetry.h"
#include "board/hal.h"
#include "core/imu_input.h"

/* The longest packet the app sends on the device links: the MIP filter message format
 * with two fields (16 bytes); Dynamixel: the SYNC_WRITE of goal torque (14 bytes). */
#define APP_TX_MAX 24

#define APP_BOTH_SERVOS 0x03u

/* What one Dynamixel boot step does. */
enum dxl_op_kind {
    OP_PING,      /* reply required */
    OP_WRITE,     /* reply required */
    OP_WRITE_OPT, /* a reply is checked if one comes within the timeout */
    OP_READ,      /* reply required, len bytes, must equal value */
    OP_SYNC,      /* broadcast SYNC_WRITE to both servos, no reply */
    OP_WAIT_IMU,  /* nothing to send: wait for the IMU to be ready */
    OP_SKIP,      /* nothing to send in this build's actuation mode */
    OP_DONE
};

typedef struct {
    uint8_t kind;
    uint8_t id;
    uint8_t addr;
    uint8_t len;
    uint16_t value;
} dxl_op_t;

static const uint8_t k_ids[2] = {APP_SERVO_ID_1, APP_SERVO_ID_2};

static void inc16(uint16_t *c)
{
    if (*c != 0xFFFFu) (*c)++;
}

static void add16(uint16_t *c, uint16_t n)
{
    *c = (uint16_t)((uint32_t)*c + n > 0xFFFFu ? 0xFFFFu : *c + n);
}

static uint8_t elapsed(uint32_t now, uint32_t since, uint32_t limit)
{
    return (uint32_t)(now - since) >= limit;
}

/* 0 or 1 for a configured servo ID, 2 for any other. */
static uint8_t servo_index(uint8_t id)
{
    return id == APP_SERVO_ID_1 ? 0u : (id == APP_SERVO_ID_2 ? 1u : 2u);
}

static void send(app_t *a, uint8_t port, const uint8_t *buf, int16_t n)
{
    uint16_t put;
    if (n <= 0) return; /* a builder refused: not possible with the app's fixed sizes */
    put = hal_serial_write(port, buf, (uint16_t)n);
    if (put < (uint16_t)n) add16(&a->cnt.tx_dropped, (uint16_t)((uint16_t)n - put));
}

/* SYNC_WRITE of one value (1 or 2 bytes, little-endian) per servo at addr. */
static void send_sync(app_t *a, uint8_t addr, uint8_t len, uint16_t v0, uint16_t v1)
{
    uint8_t buf[APP_TX_MAX];
    uint8_t data[4];
    uint8_t n = 0;
    data[n++] = (uint8_t)(v0 & 0xFFu);
    if (len == 2) data[n++] = (uint8_t)(v0 >> 8);
    data[n++] = (uint8_t)(v1 & 0xFFu);
    if (len == 2) data[n++] = (uint8_t)(v1 >> 8);
    send(a, HAL_PORT_DXL, buf, dxl_build_sync_write(buf, sizeof buf, addr, len, k_ids, data, 2));
}

/* Torque off: goal 0 (APP_GOAL_ADDR), then torque enable 0 (24), both by SYNC_WRITE. */
static void send_torque_off(app_t *a)
{
    send_sync(a, APP_GOAL_ADDR, 2, 0, 0);
    send_sync(a, DXL_ADDR_TORQUE_ENABLE, 1, 0, 0);
    a->torque_off_due = 0;
}

static void send_bulk_read(app_t *a, uint32_t now)
{
    uint8_t buf[APP_TX_MAX];
    send(a, HAL_PORT_DXL, buf, dxl_build_bulk_read_present(buf, sizeof buf, k_ids, 2));
    a->bulk_got = 0;
    a->bus.waiting = 1;
    a->bus.sent_us = now;
}

/* boot refused the EEPROM's block and no save has written a good one since (app.h) */
static uint8_t params_on_defaults(const app_t *a)
{
    return (uint8_t)(a->param_load != APP_PARAM_LOADED && a->param_load != APP_PARAM_BLANK);
}

static void send_telemetry(app_t *a, uint8_t flags, uint32_t t_us)
{
    uint8_t buf[APP_TELEM_FRAME];
    uint8_t n;
    if (params_on_defaults(a)) flags = (uint8_t)(flags | APP_FLAG_PARAM_DEFAULTS);
    n = app_telemetry_frame(a, flags, t_us, buf, sizeof buf);
    /* Only whole frames, and only onto an idle line: a frame still leaving (6.25 ms of 8)
     * means the link is behind; skipping one shows as a gap in seq. */
    if (n != 0 && hal_serial_tx_pending(HAL_PORT_TELEMETRY) == 0) {
        send(a, HAL_PORT_TELEMETRY, buf, (int16_t)n);
    }
    a->seq++;
}

/* Enter FAULT (the first fault is kept); torque off goes out as soon as the bus is free. */
static void fault(app_t *a, uint8_t code, uint8_t id, uint8_t info)
{
    if (a->state == APP_STATE_FAULT) return;
    a->state = APP_STATE_FAULT;
    a->fault = code;
    a->fault_id = id;
    a->fault_info = info;
    omb_core_disarm(&a->core);
    a->out.torque_on = 0;
    a->out.goal_torque[0] = 0;
    a->out.goal_torque[1] = 0;
    a->torque_off_due = 1;
}

static void note_servo_error(app_t *a, uint8_t k, uint8_t error)
{
    if (k < 2 && error != 0) {
        a->servo_error[k] = error;
        inc16(&a->cnt.servo_errors[k]);
    }
}

/* ---------------------------------------------------------------- Dynamixel boot */

static dxl_op_t dxl_boot_op(uint8_t step)
{
    dxl_op_t op = {OP_DONE, DXL_BROADCAST_ID, 0, 1, 0};
    if (step < 2 * APP_DXL_SERVO_STEPS) {
        op.id = k_ids[step / APP_DXL_SERVO_STEPS];
        switch (step % APP_DXL_SERVO_STEPS) {
        case APP_DXL_PING:
            op.kind = OP_PING;
            break;
        case APP_DXL_LEVEL_ALL:
            op.kind = OP_WRITE_OPT;
            op.addr = DXL_ADDR_STATUS_RETURN_LEVEL;
            op.value = 2;
            break;
        case APP_DXL_TORQUE_OFF:
            op.kind = OP_WRITE;
            op.addr = DXL_ADDR_TORQUE_ENABLE;
            op.value = 0;
            break;
        case APP_DXL_TORQUE_MODE:
            op.kind = OP_WRITE;
            op.addr = DXL_ADDR_TORQUE_CONTROL_MODE;
            op.value = OMB_ACTUATION_WHEEL ? 0 : 1;
            break;
        case APP_DXL_ANGLE_LIMITS: /* CW (6) and CCW (8) Angle Limit both 0: wheel mode */
            op.kind = OMB_ACTUATION_WHEEL ? OP_WRITE : OP_SKIP;
            op.addr = DXL_ADDR_CW_ANGLE_LIMIT;
            op.len = 4;
            op.value = 0;
            break;
        case APP_DXL_RETURN_DELAY:
            op.kind = OP_WRITE;
            op.addr = DXL_ADDR_RETURN_DELAY;
            op.value = APP_RETURN_DELAY;
            break;
        case APP_DXL_TORQUE_LIMIT:
            op.kind = OP_WRITE;
            op.addr = DXL_ADDR_TORQUE_LIMIT;
            op.len = 2;
            op.value = APP_TORQUE_LIMIT;
            break;
        case APP_DXL_LEVEL_READ:
            op.kind = OP_WRITE_OPT;
            op.addr = DXL_ADDR_STATUS_RETURN_LEVEL;
            op.value = 1;
            break;
        default: /* APP_DXL_LEVEL_CHECK */
            op.kind = OP_READ;
            op.addr = DXL_ADDR_STATUS_RETURN_LEVEL;
            op.value = 1;
            break;
        }
        return op;
    }
    switch (step) {
    case APP_DXL_GOAL_ZERO:
        op.kind = OP_SYNC;
        op.addr = APP_GOAL_ADDR;
        op.len = 2;
        break;
    case APP_DXL_WAIT_IMU:
        op.kind = OP_WAIT_IMU;
        break;
    case APP_DXL_TORQUE_ON:
        op.kind = OP_SYNC;
        op.addr = DXL_ADDR_TORQUE_ENABLE;
        op.value = 1;
        break;
    case APP_DXL_ON_CHECK_1:
    case APP_DXL_ON_CHECK_2:
        op.kind = OP_READ;
        op.id = k_ids[step - APP_DXL_ON_CHECK_1];
        op.addr = DXL_ADDR_TORQUE_ENABLE;
        op.value = 1;
        break;
    default:
        break;
    }
    return op;
}

static void link_advance(app_link_t *l)
{
    l->step++;
    l->tries = 0;
    l->waiting = 0;
}

/* Another try if any are left (the next poll sends it), else the fault. */
static void link_retry(app_t *a, app_link_t *l, uint8_t retries, uint8_t code, uint8_t id,
                       uint8_t info)
{
    l->waiting = 0;
    if (l->tries > retries) fault(a, code, id, info);
}

static void arm(app_t *a, uint32_t now)
{
    omb_core_arm(&a->core);
    a->state = APP_STATE_RUN;
    a->miss[0] = 0;
    a->miss[1] = 0;
    a->enc_fresh = 0;
    a->imu_us = now; /* the watchdog counts from here */
    /* so far in the past that the first filter packet starts the step schedule */
    a->imu_sched_us = now - (uint32_t)(2UL * (OMB_CONTROL_PERIOD_US + APP_IMU_EARLY_US));
    a->step_us = now;
    send_bulk_read(a, now); /* the first step's encoder readings */
}

static void dxl_boot_send(app_t *a, uint32_t now)
{
    uint8_t buf[APP_TX_MAX];
    int16_t n = 0;
    dxl_op_t op;
    uint8_t guard;

    /* Steps without replies follow each other in one poll; the loop is bounded. */
    for (guard = 0; guard < 4 && a->state == APP_STATE_BOOT && !a->bus.waiting; guard++) {
        op = dxl_boot_op(a->bus.step);
        switch (op.kind) {
        case OP_PING:
            n = dxl_build_ping(buf, sizeof buf, op.id);
            break;
        case OP_WRITE:
        case OP_WRITE_OPT:
            if (op.len == 4) { /* both Angle Limits, 0 (the one 4-byte write) */
                static const uint8_t zeros[4] = {0, 0, 0, 0};
                n = dxl_build_write(buf, sizeof buf, op.id, op.addr, zeros, 4);
            } else {
                n = op.len == 2 ? dxl_build_write_u16(buf, sizeof buf, op.id, op.addr, op.value)
                                : dxl_build_write_u8(buf, sizeof buf, op.id, op.addr,
                                                     (uint8_t)op.value);
            }
            break;
        case OP_READ:
            n = dxl_build_read(buf, sizeof buf, op.id, op.addr, op.len);
            break;
        case OP_SYNC:
            send_sync(a, op.addr, op.len, op.value, op.value);
            link_advance(&a->bus);
            continue;
        case OP_WAIT_IMU:
            if (a->imu.step != APP_IMU_READY) return;
            link_advance(&a->bus);
            continue;
        case OP_SKIP:
            link_advance(&a->bus);
            continue;
        default: /* OP_DONE */
            arm(a, now);
            return;
        }
        send(a, HAL_PORT_DXL, buf, n);
        a->bus.tries++;
        a->bus.waiting = 1;
        a->bus.sent_us = now;
    }
}

static void dxl_boot_status(app_t *a, const dxl_packet *pkt)
{
    dxl_op_t op = dxl_boot_op(a->bus.step);
    uint8_t k = servo_index(pkt->id);
    uint16_t value;

    if (!a->bus.waiting || pkt->id != op.id) {
        inc16(&a->cnt.dxl_unexpected);
        note_servo_error(a, k, pkt->error);
        return;
    }
    if (pkt->error != 0) {
        note_servo_error(a, k, pkt->error);
        if (pkt->error & APP_SERVO_FATAL_ERRORS) {
            fault(a, APP_FAULT_SERVO_ERROR, pkt->id, pkt->error);
        } else {
            link_retry(a, &a->bus, APP_DXL_RETRIES, APP_FAULT_SERVO_ERROR, pkt->id, pkt->error);
        }
        return;
    }
    if (op.kind == OP_READ) {
        if (pkt->n_params != op.len) {
            link_retry(a, &a->bus, APP_DXL_RETRIES, APP_FAULT_SERVO_CONFIG, pkt->id, 0xFF);
            return;
        }
        value = op.len == 2 ? dxl_get_u16(pkt->params) : pkt->params[0];
        if (value != op.value) {
            link_retry(a, &a->bus, APP_DXL_RETRIES, APP_FAULT_SERVO_CONFIG, pkt->id,
                       (uint8_t)value);
            return;
        }
    } else if (pkt->n_params != 0) {
        /* a PING or WRITE status carries no parameters: not the answer to this request */
        inc16(&a->cnt.dxl_unexpected);
        return;
    }
    link_advance(&a->bus);
}

static void dxl_boot_timeout(app_t *a)
{
    dxl_op_t op = dxl_boot_op(a->bus.step);
    uint8_t k = servo_index(op.id);
    if (op.kind == OP_WRITE_OPT) { /* the servo kept silent: its level was below 2 */
        link_advance(&a->bus);
        return;
    }
    if (k < 2) inc16(&a->cnt.dxl_timeouts[k]);
    link_retry(a, &a->bus, APP_DXL_RETRIES, APP_FAULT_SERVO_TIMEOUT, op.id, 0);
}

/* ---------------------------------------------------------------- IMU boot */

static int16_t imu_build(uint8_t step, uint8_t *buf, uint8_t *set, uint8_t *cmd)
{
    const uint8_t fields[2] = {MIP_FILTER_EULER, MIP_FILTER_RATE};
    const uint16_t decimation[2] = {APP_IMU_DECIMATION, APP_IMU_DECIMATION};
    switch (step) {
    case APP_IMU_SET_IDLE:
        *set = MIP_SET_BASE;
        *cmd = MIP_CMD_SET_IDLE;
        return mip_build_set_idle(buf, APP_TX_MAX);
    case APP_IMU_STREAM_OFF:
        *set = MIP_SET_3DM;
        *cmd = MIP_CMD_STREAM_ENABLE;
        return mip_build_stream_enable(buf, APP_TX_MAX, MIP_STREAM_IMU, 0);
    case APP_IMU_FORMAT:
        *set = MIP_SET_3DM;
        *cmd = MIP_CMD_FILTER_MESSAGE_FORMAT;
        return mip_build_filter_message_format(buf, APP_TX_MAX, fields, decimation, 2);
    case APP_IMU_STREAM_ON:
        *set = MIP_SET_3DM;
        *cmd = MIP_CMD_STREAM_ENABLE;
        return mip_build_stream_enable(buf, APP_TX_MAX, MIP_STREAM_FILTER, 1);
    default: /* APP_IMU_RESUME */
        *set = MIP_SET_BASE;
        *cmd = MIP_CMD_RESUME;
        return mip_build_resume(buf, APP_TX_MAX);
    }
}

static void imu_boot_send(app_t *a, uint32_t now)
{
    uint8_t buf[APP_TX_MAX];
    uint8_t set;
    uint8_t cmd;
    if (a->state == APP_STATE_FAULT || a->imu.waiting || a->imu.step >= APP_IMU_FIRST_SAMPLE) {
        return;
    }
    send(a, HAL_PORT_IMU, buf, imu_build(a->imu.step, buf, &set, &cmd));
    a->imu.tries++;
    a->imu.waiting = 1;
    a->imu.sent_us = now;
}

static void imu_boot_ack(app_t *a, uint32_t now)
{
    const mip_values *v = &a->mip.values;
    uint8_t buf[APP_TX_MAX];
    uint8_t set;
    uint8_t cmd;
    if (!a->imu.waiting || a->imu.step >= APP_IMU_FIRST_SAMPLE) return;
    (void)imu_build(a->imu.step, buf, &set, &cmd);
    if (v->ack_set != set || v->ack_command != cmd) return; /* not this command's */
    if (v->ack_error != MIP_ACK_OK) {
        link_retry(a, &a->imu, APP_MIP_RETRIES, APP_FAULT_IMU_NACK, cmd, v->ack_error);
        return;
    }
    link_advance(&a->imu);
    if (a->imu.step == APP_IMU_FIRST_SAMPLE) {
        a->imu.waiting = 1; /* now for data */
        a->imu.sent_us = now;
    }
}

static void imu_boot_timeout(app_t *a)
{
    uint8_t buf[APP_TX_MAX];
    uint8_t set;
    uint8_t cmd;
    if (a->imu.step == APP_IMU_FIRST_SAMPLE) {
        a->imu.waiting = 0;
        fault(a, APP_FAULT_IMU_STREAM, MIP_SET_FILTER, 0);
        return;
    }
    (void)imu_build(a->imu.step, buf, &set, &cmd);
    inc16(&a->cnt.imu_timeouts);
    link_retry(a, &a->imu, APP_MIP_RETRIES, APP_FAULT_IMU_TIMEOUT, cmd, 0);
}

/* ---------------------------------------------------------------- the cycle */

/* The bulk read is over (both answered, or its time is up): count the misses. When the
 * first servo in the list is silent the second never answers (it waits for the first's
 * status, e-manual BULK_READ): only the first silent one is blamed. */
static void bulk_close(app_t *a)
{
    uint8_t k;
    a->bus.waiting = 0;
    if (a->bulk_got == APP_BOTH_SERVOS) {
        a->enc_fresh = 1;
        a->miss[0] = 0;
        a->miss[1] = 0;
        return;
    }
    while (dxl_parser_pending(&a->dxl) != 0) { /* a dead partial status: rescan it */
        uint8_t ev = dxl_parser_flush(&a->dxl);
        if (ev == DXL_EV_PACKET) inc16(&a->cnt.dxl_unexpected);
        if (ev == DXL_EV_NONE) break;
    }
    for (k = 0; k < 2; k++) {
        if (a->bulk_got & (1u << k)) {
            a->miss[k] = 0;
            continue;
        }
        inc16(&a->cnt.dxl_timeouts[k]);
        if (a->miss[k] < 255) a->miss[k]++;
        if (a->miss[k] >= APP_SERVO_MISS_LIMIT) fault(a, APP_FAULT_SERVO_TIMEOUT, k_ids[k], 0);
        break;
    }
}

static void bulk_status(app_t *a, const dxl_packet *pkt)
{
    uint8_t k = servo_index(pkt->id);
    uint16_t pos;
    int16_t speed;
    if (k >= 2 || !a->bus.waiting || (a->bulk_got & (1u << k))) {
        inc16(&a->cnt.dxl_unexpected);
        note_servo_error(a, k, pkt->error);
        return;
    }
    note_servo_error(a, k, pkt->error);
    if (pkt->error & APP_SERVO_FATAL_ERRORS) fault(a, APP_FAULT_SERVO_ERROR, pkt->id, pkt->error);
    if (dxl_decode_present(pkt, &pos, &speed) == 0) {
        a->sens.enc_pos[k] = pos;
        a->sens.enc_speed[k] = dxl_get_u16(&pkt->params[2]); /* the raw word, bit 10 = CW */
        a->bulk_got = (uint8_t)(a->bulk_got | (1u << k));
    }
    if (a->bulk_got == APP_BOTH_SERVOS) bulk_close(a);
}

/* ---------------------------------------------------------------- parameters (params.h) */

/* A reply frame: A5 5C | LEN | cmd | result | data | CK_A CK_B (LEN = 2 + n). The data is
 * already at buf + 5 (built in place: one buffer on the stack, not two). */
static void send_reply_in(app_t *a, uint8_t *buf, uint8_t cmd, uint8_t result, uint8_t n)
{
    uint8_t ck_a = 0;
    uint8_t ck_b = 0;
    uint8_t k;
    uint8_t len = (uint8_t)(7u + n); /* sync 2, LEN, cmd, result, data, CK 2 */
    buf[0] = APP_CMD_SYNC1;
    buf[1] = APP_REPLY_SYNC2;
    buf[2] = (uint8_t)(2u + n);
    buf[3] = cmd;
    buf[4] = result;
    for (k = 0; k < (uint8_t)(len - 2u); k++) {
        ck_a = (uint8_t)(ck_a + buf[k]);
        ck_b = (uint8_t)(ck_b + ck_a);
    }
    buf[len - 2u] = ck_a;
    buf[len - 1u] = ck_b;
    send(a, HAL_PORT_TELEMETRY, buf, (int16_t)len);
}

static void send_reply(app_t *a, uint8_t cmd, uint8_t result, const uint8_t *data, uint8_t n)
{
    uint8_t buf[9]; /* the short replies: COUNT (2 data bytes), SAVE (1), RESET (0) */
    memcpy(buf + 5, data, n);
    send_reply_in(a, buf, cmd, result, n);
}

static uint8_t put16(uint8_t *p, int16_t v)
{
    uint16_t u = (uint16_t)v;
    p[0] = (uint8_t)(u & 0xFFu);
    p[1] = (uint8_t)(u >> 8);
    return 2;
}

/* PARAM_GET's reply (and PARAM_SET's, with the value in force). */
static void send_param(app_t *a, uint8_t cmd, uint8_t result, uint8_t i)
{
    uint8_t buf[APP_REPLY_MAX];
    uint8_t *data = buf + 5;
    app_param_def_t d;
    uint8_t n = 0;
    uint8_t k;
    data[n++] = i;
    if (!app_param_def(i, &d)) {
        send_reply_in(a, buf, cmd, APP_PARAM_ERR_INDEX, n);
        return;
    }
    n = (uint8_t)(n + put16(data + n, app_param_read(&a->core.cfg, i)));
    n = (uint8_t)(n + put16(data + n, d.min));
    n = (uint8_t)(n + put16(data + n, d.max));
    n = (uint8_t)(n + put16(data + n, app_param_default(i)));
    data[n++] = d.type;
    data[n++] = d.frac;
    data[n++] = d.flags;
    for (k = 0; k < APP_PARAM_NAME_MAX && d.name[k] != 0; k++) data[n++] = (uint8_t)d.name[k];
    send_reply_in(a, buf, cmd, result, n);
}

/* The core runs: only parameters marked safe may change, and nothing is saved or reset. */
static uint8_t armed(const app_t *a)
{
    return (uint8_t)(a->state == APP_STATE_RUN);
}

/* Parameter i = value from now on (between two control steps: the step after sees all of
 * it); the reply says what is in force. Written in place (no copy of the configuration on
 * the stack): app_param_write changes nothing unless the value is good, and
 * omb_core_configure then derives what the step needs from it. */
static void param_apply(app_t *a, uint8_t i, int16_t value)
{
    uint8_t r = app_param_write(&a->core.cfg, i, value, armed(a));
    if (r == APP_PARAM_OK) omb_core_configure(&a->core, &a->core.cfg);
    send_param(a, APP_CMD_PARAM_SET, r, i);
}

/* Before a control step: the set waiting for it. */
static void params_due(app_t *a)
{
    if (a->param_due == 0u) return;
    param_apply(a, (uint8_t)(a->param_due - 1u), a->param_value);
    a->param_due = 0;
}

static void on_param_command(app_t *a, const app_cmd_t *cmd)
{
    uint8_t data[2] = {0, 0};
    if (cmd->cmd == APP_CMD_PARAM_COUNT) {
        data[0] = APP_PARAM_COUNT;
        data[1] = a->param_load;
        send_reply(a, cmd->cmd, APP_PARAM_OK, data, 2);
    } else if (cmd->cmd == APP_CMD_PARAM_GET) {
        send_param(a, cmd->cmd, APP_PARAM_OK, cmd->args[0]);
    } else if (cmd->cmd == APP_CMD_PARAM_SET) {
        if (!armed(a)) { /* no step runs: at once (after one left waiting by a fault) */
            params_due(a);
            param_apply(a, cmd->args[0], app_cmd_i16(cmd, 1));
        } else if (a->param_due != 0u) {
            send_param(a, cmd->cmd, APP_PARAM_ERR_BUSY, cmd->args[0]);
        } else if (cmd->args[0] >= APP_PARAM_COUNT) {
            send_param(a, cmd->cmd, APP_PARAM_ERR_INDEX, cmd->args[0]);
        } else {
            a->param_due = (uint8_t)(cmd->args[0] + 1u); /* run_step applies and answers */
            a->param_value = app_cmd_i16(cmd, 1);
        }
    } else if (armed(a)) { /* SAVE blocks for milliseconds; RESET changes every parameter */
        send_reply(a, cmd->cmd, APP_PARAM_ERR_ARMED, data, cmd->cmd == APP_CMD_PARAM_SAVE);
    } else if (cmd->cmd == APP_CMD_PARAM_SAVE) {
        data[0] = app_param_save(&a->core.cfg);
        a->param_load = APP_PARAM_LOADED; /* the block is good now */
        send_reply(a, cmd->cmd, APP_PARAM_OK, data, 1);
    } else if (cmd->cmd == APP_CMD_PARAM_RESET) {
        omb_config_default(&a->core.cfg); /* in place, as param_apply */
        omb_core_configure(&a->core, &a->core.cfg);
        send_reply(a, cmd->cmd, APP_PARAM_OK, data, 0);
    }
}

/* The control step: the core, then the goal words (APP_GOAL_ADDR), then the next bulk read. */
static void run_step(app_t *a, uint8_t imu_fresh, uint8_t watchdog)
{
    uint32_t now = hal_micros();
    uint8_t flags;
    if (a->bus.waiting) bulk_close(a); /* late answers are no use any more */
    flags = (uint8_t)((imu_fresh ? OMB_IMU_FRESH : 0) | (a->enc_fresh ? OMB_ENC_FRESH : 0));
    a->enc_fresh = 0;
    a->step_us = now;
    if (a->state == APP_STATE_RUN) {
        params_due(a); /* a set takes effect here, whole, at a period's start */
        a->sens.flags = flags;
        omb_core_step(&a->core, &a->sens, &a->out);
        if (!a->out.torque_on) {
            fault(a, APP_FAULT_CORE, 0, a->out.fault);
        } else {
            send_sync(a, APP_GOAL_ADDR, 2, a->out.goal_torque[0], a->out.goal_torque[1]);
            send_bulk_read(a, now);
        }
    }
    if (a->torque_off_due) send_torque_off(a);
    /* IMU_FRESH / ENC_FRESH are the core's bit values */
    flags = (uint8_t)(flags | APP_FLAG_STEP | (watchdog ? APP_FLAG_WATCHDOG : 0) |
                      (a->out.torque_on ? APP_FLAG_TORQUE_ON : 0));
    a->step_flags = flags;
    send_telemetry(a, flags, now);
}

/* A filter packet with both fields: into the sensors if every value is good. */
static uint8_t imu_sample(app_t *a)
{
    const mip_values *v = &a->mip.values;
    int16_t th[2];
    int16_t rate[2];
    uint8_t bad = a->mip.last.nonfinite;
    /* Mounting (sim_hw/devices/sensors.py, the one place it is decided: the GX4 z down, x
     * backwards): MIP pitch = theta1, MIP roll = theta2, and the rates about the sensor's
     * y and x axes are dtheta1 and dtheta2 (cos theta1) on flat ground. */
    bad |= omb_imu_angle_from_float(v->filter_euler_rpy_rad[1], &th[0]);
    bad |= omb_imu_angle_from_float(v->filter_euler_rpy_rad[0], &th[1]);
    bad |= omb_imu_rate_from_float(v->filter_rate_rad_s[1], &rate[0]);
    bad |= omb_imu_rate_from_float(v->filter_rate_rad_s[0], &rate[1]);
    /* valid flags (u16 after each field): 1 = valid */
    if ((v->filter_euler_valid & 1u) == 0 || (v->filter_rate_valid & 1u) == 0) bad = 1;
    if (bad) {
        inc16(&a->cnt.imu_rejected);
        return 0;
    }
    a->sens.theta[0] = th[0];
    a->sens.theta[1] = th[1];
    a->sens.dtheta[0] = rate[0];
    a->sens.dtheta[1] = rate[1];
    return 1;
}

/* A filter packet at now: 1 when it is due a step (options.h, APP_IMU_EARLY_US), and the
 * schedule moves on; 0 when it comes too early. */
static uint8_t imu_on_schedule(app_t *a, uint32_t now)
{
    const uint32_t period = OMB_CONTROL_PERIOD_US;
    const uint32_t early = APP_IMU_EARLY_US;
    const uint32_t slew = APP_IMU_SLEW_US;
    uint32_t d = now - a->imu_sched_us;
    /* the schedule may be up to `early` ahead of now (a too-fast stream): d wraps past 2^31 */
    if (d >= 0x80000000UL || d < period - early) return 0;
    if (d > period + early) {
        a->imu_sched_us = now; /* late (a dropout, the first packet): start again from here */
    } else if (d < period - slew) {
        a->imu_sched_us += period - slew;
    } else if (d > period + slew) {
        a->imu_sched_us += period + slew;
    } else {
        a->imu_sched_us = now;
    }
    return 1;
}

static void on_mip_packet(app_t *a, uint32_t now)
{
    const mip_packet *pk = &a->mip.last;
    const uint8_t both = MIP_HAS_FILTER_EULER | MIP_HAS_FILTER_RATE;
    uint8_t fresh;
    if (pk->present & MIP_HAS_ACK) {
        if (a->state == APP_STATE_BOOT) imu_boot_ack(a, now);
        return;
    }
    if (pk->descriptor_set != MIP_SET_FILTER || (pk->present & both) != both) return;
    fresh = imu_sample(a);
    if (a->state == APP_STATE_RUN) {
        if (!imu_on_schedule(a, now)) {
            inc16(&a->cnt.imu_early); /* the sample waits for the next step */
            return;
        }
        a->imu_us = now;
        run_step(a, fresh, 0);
    } else if (a->state == APP_STATE_BOOT && fresh && a->imu.step == APP_IMU_FIRST_SAMPLE) {
        link_advance(&a->imu); /* APP_IMU_READY */
    }
}

static void on_dxl_packet(app_t *a)
{
    const dxl_packet *pkt = &a->dxl.last;
    if (a->bus.step == APP_DXL_DONE) { /* armed: the cycle's bulk reads */
        bulk_status(a, pkt);
    } else if (a->state == APP_STATE_BOOT) {
        dxl_boot_status(a, pkt);
    } else { /* a fault during boot: the answer in flight came, the bus is free */
        note_servo_error(a, servo_index(pkt->id), pkt->error);
        if (a->bus.waiting) {
            a->bus.waiting = 0;
        } else {
            inc16(&a->cnt.dxl_unexpected);
        }
    }
}

static void on_command(app_t *a, const app_cmd_t *cmd)
{
    if (cmd->cmd == APP_CMD_SET_VELOCITY) {
        omb_core_set_velocity(&a->core, app_cmd_i16(cmd, 0), app_cmd_i16(cmd, 2));
    } else if (cmd->cmd == APP_CMD_DISARM) {
        fault(a, APP_FAULT_COMMAND, 0, 0);
    } else {
        on_param_command(a, cmd);
    }
}

/* ---------------------------------------------------------------- entry points */

void app_config_get(app_config_t *c)
{
    memset(c, 0, sizeof(*c));
    c->servo_id[0] = APP_SERVO_ID_1;
    c->servo_id[1] = APP_SERVO_ID_2;
    c->dxl_baud = APP_DXL_BAUD;
    c->imu_baud = APP_IMU_BAUD;
    c->telemetry_baud = APP_TELEMETRY_BAUD;
    c->dxl_reply_timeout_us = APP_DXL_REPLY_TIMEOUT_US;
    c->dxl_bulk_timeout_us = APP_DXL_BULK_TIMEOUT_US;
    c->dxl_retries = APP_DXL_RETRIES;
    c->servo_miss_limit = APP_SERVO_MISS_LIMIT;
    c->servo_fatal_errors = APP_SERVO_FATAL_ERRORS;
    c->return_delay = APP_RETURN_DELAY;
    c->torque_limit = APP_TORQUE_LIMIT;
    c->mip_reply_timeout_us = APP_MIP_REPLY_TIMEOUT_US;
    c->mip_retries = APP_MIP_RETRIES;
    c->imu_decimation = APP_IMU_DECIMATION;
    c->imu_first_sample_us = APP_IMU_FIRST_SAMPLE_US;
    c->watchdog_us = APP_WATCHDOG_US;
    c->rx_budget = APP_RX_BUDGET;
    c->cmd_gap_us = APP_CMD_GAP_US;
}

void app_init(app_t *a)
{
    memset(a, 0, sizeof(*a));
    (void)hal_serial_set_baud(HAL_PORT_TELEMETRY, APP_TELEMETRY_BAUD);
    (void)hal_serial_set_baud(HAL_PORT_DXL, APP_DXL_BAUD);
    (void)hal_serial_set_baud(HAL_PORT_IMU, APP_IMU_BAUD);
    omb_core_init(&a->core);
    {
        omb_config_t cfg = a->core.cfg; /* the compiled defaults */
        a->param_load = app_param_load(&cfg);
        if (a->param_load == APP_PARAM_LOADED) omb_core_configure(&a->core, &cfg);
    }
    dxl_parser_init(&a->dxl);
    mip_parser_init(&a->mip);
    app_cmd_init(&a->cmd, APP_CMD_GAP_US);
    a->state = APP_STATE_BOOT;
    a->step_us = hal_micros();
    (void)hal_take_ticks(); /* ticks before the app existed mean nothing */
}

void app_poll(app_t *a)
{
    uint32_t now = hal_micros();
    uint16_t budget;
    uint8_t ticks;
    int16_t c;
    uint8_t ev;

    /* 1. the bus first, so a step that follows in this poll has its encoder readings */
    for (budget = 0; budget < APP_RX_BUDGET && (c = hal_serial_read(HAL_PORT_DXL)) >= 0;
         budget++) {
        for (ev = dxl_parser_feed(&a->dxl, (uint8_t)c); ev != DXL_EV_NONE;
             ev = dxl_parser_poll(&a->dxl)) {
            if (ev == DXL_EV_PACKET) on_dxl_packet(a);
        }
    }
    /* 2. the IMU: a complete filter packet runs the step at once */
    for (budget = 0; budget < APP_RX_BUDGET && (c = hal_serial_read(HAL_PORT_IMU)) >= 0;
         budget++) {
        for (ev = mip_parser_feed(&a->mip, (uint8_t)c); ev != MIP_EV_NONE;
             ev = mip_parser_poll(&a->mip)) {
            if (ev == MIP_EV_PACKET) on_mip_packet(a, hal_micros());
        }
    }
    /* 3. commands on the telemetry port (command.h); the poll after the bytes drops a
     * partial frame once the line has been quiet for APP_CMD_GAP_US */
    now = hal_micros();
    for (budget = 0; budget < APP_RX_BUDGET && (c = hal_serial_read(HAL_PORT_TELEMETRY)) >= 0;
         budget++) {
        app_cmd_t cmd;
        uint8_t got;
        for (got = app_cmd_feed(&a->cmd, (uint8_t)c, now, &cmd); got;
             got = app_cmd_poll(&a->cmd, now, &cmd)) {
            on_command(a, &cmd);
        }
    }
    {
        app_cmd_t cmd;
        while (app_cmd_poll(&a->cmd, now, &cmd)) on_command(a, &cmd);
    }

    now = hal_micros();
    /* 4. timeouts */
    if (a->bus.waiting) {
        if (a->bus.step == APP_DXL_DONE) {
            if (elapsed(now, a->bus.sent_us, APP_DXL_BULK_TIMEOUT_US)) bulk_close(a);
        } else if (elapsed(now, a->bus.sent_us, APP_DXL_REPLY_TIMEOUT_US)) {
            if (a->state == APP_STATE_BOOT) {
                dxl_boot_timeout(a);
            } else {
                a->bus.waiting = 0; /* fault during boot: nothing more will come */
            }
        }
    }
    if (a->state == APP_STATE_BOOT && a->imu.waiting) {
        uint32_t limit = a->imu.step == APP_IMU_FIRST_SAMPLE ? APP_IMU_FIRST_SAMPLE_US
                                                             : APP_MIP_REPLY_TIMEOUT_US;
        if (elapsed(now, a->imu.sent_us, limit)) imu_boot_timeout(a);
    }

    /* 5. boot requests */
    if (a->state == APP_STATE_BOOT) {
        imu_boot_send(a, now);
        dxl_boot_send(a, now);
    }

    /* 6. the 125 Hz tick: watchdog step, or a boot/fault frame */
    ticks = hal_take_ticks();
    if (ticks != 0) {
        if (a->state == APP_STATE_RUN) {
            if (elapsed(now, a->imu_us, APP_WATCHDOG_US)) {
                inc16(&a->cnt.imu_missed);
                run_step(a, 0, 1);
            }
        } else {
            if (a->state == APP_STATE_FAULT) a->torque_off_due = 1; /* again, every tick */
            send_telemetry(a, 0, now);
        }
    }
    /* 7. torque off once the bus is free (not while servos answer a bulk read) */
    if (a->torque_off_due && !a->bus.waiting) send_torque_off(a);
}

/* How app_idle batches an IMU packet's middle bytes: a batch of APP_IMU_WAKE_BATCH
 * (options.h) is parsed within (BATCH + 1) * 32 us; the tail is the bytes that take at least
 * that long to arrive at APP_IMU_BAUD (10 bits a byte), plus one for margin. At 115200:
 * 9 * 32 us over 86.8 us a byte, 4 bytes, plus 1. */
#define APP_IMU_PARSE_US 32UL /* assumption, measured: see above (ATmega2560 at 16 MHz) */
#define APP_IMU_WAKE_TAIL                                                                   \
    ((((APP_IMU_WAKE_BATCH + 1UL) * APP_IMU_PARSE_US * APP_IMU_BAUD + 9999999UL) / 10000000UL) + 1UL)

uint8_t app_idle(const app_t *a)
{
    const mip_parser *m = &a->mip;
    uint16_t need;
    /* Only the clock could make a pass do something here: a reply's timeout, boot's steps,
     * a partial command's gap, a torque off waiting for the bus. */
    if (a->state == APP_STATE_BOOT || a->bus.waiting || a->torque_off_due || a->cmd.len != 0u)
        return 0;
    /* Within an IMU packet (its header read: 75 65 set len) the bytes of its middle can wait
     * in the ring and be parsed APP_IMU_WAKE_BATCH at a time; its last APP_IMU_WAKE_TAIL
     * come one by one, so the parser has caught up before the last one arrives and the
     * step starts on it as soon as without batching (docs/avr.md, the board layer, "Sleep"). */
    if (m->len < 4u || m->win[0] != MIP_SYNC1 || m->win[1] != MIP_SYNC2) return 1;
    need = (uint16_t)(4u + m->win[3] + 2u);
    need = need > m->len ? (uint16_t)(need - m->len) : 0u;
    if (need <= APP_IMU_WAKE_TAIL + 1UL) return 1;
    need = (uint16_t)(need - APP_IMU_WAKE_TAIL);
    return (uint8_t)(need < APP_IMU_WAKE_BATCH ? need : APP_IMU_WAKE_BATCH);
}
