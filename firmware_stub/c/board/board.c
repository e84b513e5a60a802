/* The board's main loop and its HAL over the host and plant links: see board.h. */
#include "board.h"

#include <string.h>

/* ------------------------------------------------------------------ plant link out */

static void plant_send(board_t *b, uint8_t id, const uint8_t *payload)
{
    uint8_t frame[PL_MAX_FRAME_SIZE];
    int k = pl_message_index(id);
    size_t n = serial_encode_frame(PL_PLANT_LINK_VERSION, id, b->plant_tx_seq[k]++, payload, pl_payload_size(id), frame);
    plat_plant_write(frame, n);
}

static void send_output(board_t *b)
{
    const fw_t *fw = &b->fw;
    const uint16_t *p = fw->pwm_us;
    pl_output_t m = {b->now_us, b->host_rx_consumed, fw->mode,
                     fw->failsafe_reason, (uint8_t)fw->handshake, p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7]};
    uint8_t payload[PL_SIZE_OUTPUT];
    pl_output_encode(&m, payload);
    plant_send(b, PL_ID_OUTPUT, payload);
    memcpy(b->last_output_pwm, fw->pwm_us, sizeof b->last_output_pwm);
    b->last_output_mode = fw->mode;
}

static void send_counters(board_t *b)
{
    const fw_counters_t *c = &b->fw.counters;
    const serial_counters_t *p = &b->plant.c; /* plant frames refused, with the messages refused */
    uint32_t plant_rejects = b->plant_rejects + p->bad_crc + p->bad_length + p->unknown_id + p->wrong_version +
                             p->truncated;
    fw_link_counters_t l;
    fw_link_counters(&b->fw, &l);
    pl_counters_t m = {c->cmds_applied, c->cmds_ignored, c->late_cmds, c->stale_cmds, c->clipped_outputs,
                       c->failsafe_count, c->pose_fixes, c->sensor_rejects, c->imu_samples, c->obstacle_fixes,
                       c->tx_dropped, c->acks_dropped, c->host_nacks, c->foreign_hellos, c->cycles_skipped,
                       l.messages_rx, l.messages_tx, l.bad_crc, l.bad_length, l.unknown_id, l.wrong_version,
                       l.truncated, l.incomplete, l.timeout, l.seq_lost, l.seq_duplicate, l.seq_reordered,
                       l.seq_resync, plant_rejects, plat_host_overruns(), b->tick_cycles_last, b->tick_cycles_max,
                       plat_stack_used()};
    uint8_t payload[PL_SIZE_COUNTERS];
    pl_counters_encode(&m, payload);
    plant_send(b, PL_ID_COUNTERS, payload);
}

/* ------------------------------------------------------------------ host link in */

static void on_lookahead_frame(void *ctx, const fw_received_t *r)
{
    board_t *b = ctx;
    pl_rx_frame_t m = {b->host_rx_total, r->id, r->seq, 0, 0};
    if (r->id == AP_ID_THRUSTER_CMD) {
        ap_thruster_cmd_t cmd;
        ap_thruster_cmd_decode(r->payload, &cmd);
        m.state_time_us = cmd.state_time_us;
        m.host_cycle = cmd.host_cycle;
    }
    uint8_t payload[PL_SIZE_RX_FRAME];
    pl_rx_frame_encode(&m, payload);
    plant_send(b, PL_ID_RX_FRAME, payload);
}

/* Moves host bytes from the platform into the ring; tells the plant of every host frame
 * completed, with the byte count at its end, and in lockstep of a full ring (msg_id 0 at the
 * count held: a TICK up to there makes room). True if bytes arrived. */
static bool pump_host(board_t *b)
{
    bool got = false;
    for (;;) {
        uint32_t held = b->host_rx_total - b->host_rx_consumed;
        size_t room = BOARD_HOST_RING - held;
        if (room == 0) { /* the rest waits in the platform's buffer */
            if (b->mode == BOARD_LOCKSTEP && !b->full_notified) {
                pl_rx_frame_t m = {b->host_rx_total, 0, 0, 0, 0};
                uint8_t payload[PL_SIZE_RX_FRAME];
                pl_rx_frame_encode(&m, payload);
                plant_send(b, PL_ID_RX_FRAME, payload);
                b->full_notified = true;
            }
            break;
        }
        b->full_notified = false;
        uint32_t at = b->host_rx_total % BOARD_HOST_RING;
        size_t contiguous = BOARD_HOST_RING - at < room ? BOARD_HOST_RING - at : room;
        size_t n = plat_host_read(b->host_ring + at, contiguous);
        if (n == 0)
            break;
        got = true;
        for (size_t k = 0; k < n; k++) { /* byte by byte, so a frame's end is exact */
            b->host_rx_total++;
            serial_decoder_feed(&b->lookahead, b->host_ring + at + k, 1, on_lookahead_frame, b);
        }
    }
    return got;
}

/* ------------------------------------------------------------------ the firmware's HAL */

static uint32_t hal_micros(void *ctx)
{
    board_t *b = ctx;
    return b->mode == BOARD_LOCKSTEP ? b->now_us : plat_micros();
}

static size_t hal_uart_read(void *ctx, uint8_t *buf, size_t max)
{
    board_t *b = ctx;
    uint32_t available = b->host_rx_total - b->host_rx_consumed;
    if (b->mode == BOARD_LOCKSTEP) { /* only what the emulator let this tick see */
        int32_t allowed = diff_u32(b->rx_horizon, b->host_rx_consumed);
        available = allowed <= 0 ? 0u : ((uint32_t)allowed < available ? (uint32_t)allowed : available);
    }
    size_t n = available < max ? available : max;
    for (size_t k = 0; k < n; k++)
        buf[k] = b->host_ring[(b->host_rx_consumed + k) % BOARD_HOST_RING];
    b->host_rx_consumed += (uint32_t)n;
    return n;
}

static size_t hal_uart_tx_free(void *ctx)
{
    (void)ctx;
    return plat_host_tx_free();
}

static void hal_uart_write(void *ctx, const uint8_t *data, size_t n)
{
    (void)ctx;
    plat_host_write(data, n);
}

/* These builds have no CAN controller (QEMU's STM32F4 has none): a store asking for CAN hears nothing. */
static bool hal_can_read(void *ctx, fw_can_frame_t *frame)
{
    (void)ctx;
    (void)frame;
    return false;
}

static size_t hal_can_tx_free(void *ctx)
{
    (void)ctx;
    return 0;
}

static void hal_can_write(void *ctx, const fw_can_frame_t *frame)
{
    (void)ctx;
    (void)frame;
}

static void hal_pwm_write(void *ctx, const uint16_t pulses_us[AP_N_THRUSTERS])
{
    /* The pulses leave through OUTPUT after the tick (send_output): the plant link is the pins. */
    (void)ctx;
    (void)pulses_us;
}

#define QUEUE_POP(b, name, cap, out)                                                                                \
    do {                                                                                                            \
        if ((b)->name##_count == 0)                                                                                 \
            return false;                                                                                           \
        *(out) = (b)->name[(b)->name##_head];                                                                       \
        (b)->name##_head = (uint8_t)(((b)->name##_head + 1u) % (cap));                                              \
        (b)->name##_count--;                                                                                        \
        return true;                                                                                                \
    } while (0)

static bool hal_imu_read(void *ctx, fw_imu_sample_t *out) { QUEUE_POP((board_t *)ctx, imu, BOARD_IMU_QUEUE, out); }
static bool pos_pose_read(void *ctx, fw_pose_fix_t *out) { QUEUE_POP((board_t *)ctx, pose, BOARD_POSE_QUEUE, out); }
static bool pos_obstacle_read(void *ctx, fw_obstacle_fix_t *out)
{
    QUEUE_POP((board_t *)ctx, obstacle, BOARD_OBSTACLE_QUEUE, out);
}

static void hal_config_load(void *ctx, fw_config_t *config)
{
    (void)ctx;
    plat_config_load(config);
}

/* ------------------------------------------------------------------ plant link in */

#define QUEUE_PUSH(b, name, cap, item)                                                                              \
    do {                                                                                                            \
        if ((b)->name##_count == (cap)) {                                                                           \
            (b)->plant_rejects++; /* more samples than a tick takes: the newest is dropped */                      \
            break;                                                                                                  \
        }                                                                                                           \
        (b)->name[((b)->name##_head + (b)->name##_count) % (cap)] = (item);                                         \
        (b)->name##_count++;                                                                                        \
    } while (0)

static fw_real micro(int32_t raw) { return (fw_real)((double)raw * 1e-6); } /* the plant link's 1e-6 scale */

static void run_tick(board_t *b, uint32_t now_us)
{
    b->now_us = now_us; /* the tick's time, which OUTPUT reports */
    uint32_t start = plat_cycles();
    fw_tick(&b->fw, now_us);
    int32_t cost = diff_u32(plat_cycles(), start);
    /* A cost below zero is a cycle count that ran back (under QEMU SysTick periods a descheduled
     * vCPU missed are raised as one interrupt): not a measurement. */
    b->tick_cycles_last = cost < 0 ? 0u : (uint32_t)cost; /* 0: not measured */
    if (b->tick_cycles_last > b->tick_cycles_max)
        b->tick_cycles_max = b->tick_cycles_last;
}

static void on_plant_message(void *ctx, const fw_received_t *r)
{
    board_t *b = ctx;
    switch (r->id) {
    case PL_ID_TICK: {
        if (b->mode == BOARD_REALTIME || b->await_host) {
            b->plant_rejects++; /* realtime was chosen: time is the board's own */
            return;
        }
        pl_tick_t m;
        pl_tick_decode(r->payload, &m);
        if (b->mode == BOARD_STARTING && (m.flags & PL_TICK_START_REALTIME)) {
            /* the board's own clock from now on, or from the host's first byte; this TICK's time unused */
            b->await_host = (m.flags & PL_TICK_AWAIT_HOST) != 0;
            if (!b->await_host)
                b->mode = BOARD_REALTIME;
            b->cycle_counters = (m.flags & PL_TICK_REPORT_COUNTERS) != 0;
            return;
        }
        if (b->mode == BOARD_LOCKSTEP && diff_u32(m.board_time_us, b->now_us) < 0) {
            /* time never runs back (BOARD-CLK-1): refused, counted, answered with the board's
             * own time so the emulator sees the mismatch instead of waiting */
            b->plant_rejects++;
            send_output(b);
            return;
        }
        b->mode = BOARD_LOCKSTEP;
        b->now_us = m.board_time_us;
        b->rx_horizon = m.rx_horizon;
        pump_host(b); /* the bytes the horizon names are read before the tick runs */
        run_tick(b, b->now_us);
        send_output(b);
        if (m.flags & PL_TICK_REPORT_COUNTERS)
            send_counters(b);
        return;
    }
    case PL_ID_IMU: {
        pl_imu_t m;
        pl_imu_decode(r->payload, &m);
        fw_imu_sample_t s = {m.meas_time_us, micro(m.roll), micro(m.pitch), micro(m.yaw),
                             micro(m.p), micro(m.q), micro(m.r)};
        QUEUE_PUSH(b, imu, BOARD_IMU_QUEUE, s);
        return;
    }
    case PL_ID_POSE: {
        pl_pose_t m;
        pl_pose_decode(r->payload, &m);
        fw_pose_fix_t f = {m.meas_time_us, micro(m.north), micro(m.east), micro(m.down), micro(m.yaw)};
        QUEUE_PUSH(b, pose, BOARD_POSE_QUEUE, f);
        return;
    }
    case PL_ID_OBSTACLE_FIX: {
        pl_obstacle_fix_t m;
        pl_obstacle_fix_decode(r->payload, &m);
        fw_obstacle_fix_t f = {m.meas_time_us, m.slot, m.shape,
                               {micro(m.semi_a), micro(m.semi_b), micro(m.semi_c)},
                               {micro(m.exp_p), micro(m.exp_q), micro(m.exp_r)},
                               {micro(m.x), micro(m.y), micro(m.z)},
                               {micro(m.vx), micro(m.vy), micro(m.vz)}};
        QUEUE_PUSH(b, obstacle, BOARD_OBSTACLE_QUEUE, f);
        return;
    }
    default: /* a board -> emulator message sent to the board */
        b->plant_rejects++;
        return;
    }
}

static bool pump_plant(board_t *b)
{
    uint8_t chunk[SERIAL_CHUNK];
    bool got = false;
    size_t n;
    while ((n = plat_plant_read(chunk, sizeof chunk)) > 0) {
        got = true;
        serial_decoder_feed(&b->plant, chunk, n, on_plant_message, b);
    }
    return got;
}

/* ------------------------------------------------------------------ the loop */

void board_init(board_t *b, bool wait_for_plant)
{
    memset(b, 0, sizeof *b);
    b->wait_for_plant = wait_for_plant;
    b->hal = (fw_hal_t){b, hal_micros, hal_uart_read, hal_uart_tx_free, hal_uart_write, hal_can_read,
                        hal_can_tx_free, hal_can_write, hal_pwm_write, hal_imu_read, hal_config_load};
    b->positioning = (fw_positioning_t){b, pos_pose_read, pos_obstacle_read};
    serial_decoder_init(&b->lookahead, &fw_host_table, b->lookahead_storage, sizeof b->lookahead_storage, NULL);
    serial_decoder_init(&b->plant, &fw_plant_table, b->plant_storage, sizeof b->plant_storage, NULL);
    b->boot_us = plat_micros();
    fw_init(&b->fw, &b->hal, &b->positioning);
    pl_plant_hello_t hello = {PL_PLANT_LINK_VERSION, AP_WIRE_VERSION, b->fw.sw_version[0], b->fw.sw_version[1],
                              b->fw.sw_version[2], AP_SCHEMA_HASH, PL_PLANT_HASH, wait_for_plant};
    uint8_t payload[PL_SIZE_PLANT_HELLO];
    pl_plant_hello_encode(&hello, payload);
    plant_send(b, PL_ID_PLANT_HELLO, payload);
    memcpy(b->last_output_pwm, b->fw.pwm_us, sizeof b->last_output_pwm);
    b->last_output_mode = b->fw.mode;
}

/* Host frames the firmware's receiver has finished: decoded, or refused (LINK_STATUS). */
static uint32_t frames_finished(const fw_t *fw)
{
    fw_link_counters_t l;
    fw_link_counters(fw, &l);
    return l.messages_rx + l.bad_crc + l.bad_length + l.unknown_id + l.wrong_version + l.truncated;
}

void board_step(board_t *b)
{
    bool input = pump_plant(b);
    if (b->mode == BOARD_STARTING && b->await_host && pump_host(b)) {
        b->mode = BOARD_REALTIME; /* the host's first bytes start the clock; the first tick reads them */
        input = true;
    } else if (b->mode != BOARD_STARTING) { /* before the mode is known, host bytes wait in the platform */
        input = pump_host(b) || input;
    }
    uint32_t now = plat_micros();
    if (b->mode == BOARD_STARTING) {
        int32_t waited = diff_u32(now, b->boot_us);
        if (b->wait_for_plant || b->await_host || waited < (int32_t)BOARD_REALTIME_GRACE_US) {
            plat_wait(b->wait_for_plant || b->await_host ? 100000u : BOARD_REALTIME_GRACE_US - (uint32_t)waited);
            return;
        }
        b->mode = BOARD_REALTIME;
    }
    if (b->mode == BOARD_LOCKSTEP) {
        plat_wait(100000u); /* everything happens on a TICK */
        return;
    }
    /* realtime: at every cycle boundary and whenever input arrives (BOARD-CLK-2); OUTPUT after a
     * tick that ran a cycle, finished a host frame (its rx_consumed dates the frames read) or
     * changed the pins, and the counters after a cycle's when the plant asked. Not after every
     * tick that read host bytes: under QEMU a frame's bytes come one by one, each waking the
     * loop, and every byte the image writes is a system call of QEMU's */
    uint32_t boundary = b->fw.next_cycle_us;
    if (input || !b->fw.booted || diff_u32(now, boundary) >= 0) {
        uint32_t finished = frames_finished(&b->fw);
        run_tick(b, now);
        bool cycled = b->fw.next_cycle_us != boundary;
        if (cycled || frames_finished(&b->fw) != finished || b->fw.mode != b->last_output_mode ||
            memcmp(b->fw.pwm_us, b->last_output_pwm, sizeof b->last_output_pwm) != 0)
            send_output(b);
        if (cycled && b->cycle_counters)
            send_counters(b);
    }
    int32_t until = diff_u32(b->fw.next_cycle_us, plat_micros());
    plat_wait(until <= 0 ? 0u : (uint32_t)until);
}

void board_run(board_t *b, bool wait_for_plant)
{
    board_init(b, wait_for_plant);
    for (;;)
        board_step(b);
}
