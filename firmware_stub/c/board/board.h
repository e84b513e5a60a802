/* The board around the firmware when it runs as its own program (the POSIX build, the STM32F405
 * image under QEMU or on a real board): the HAL over two byte links, the host link (USART1) and
 * the plant link (USART2, docs/FIRMWARE.md "The plant link"), and the main loop, in lockstep
 * (time from the emulator's TICKs) or realtime (the platform's clock).
 *
 * A platform provides the plat_* functions below; the POSIX and STM32 ones are in posix/ and
 * stm32/. Everything else, the two links' protocol included, is shared, so the program the
 * emulator runs and the image on the chip behave the same on the same bytes. */
#ifndef BOARD_H
#define BOARD_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "fw.h"

/* ---- what a platform provides ---- */
uint32_t plat_micros(void); /* the realtime board clock, u32 microseconds */
size_t plat_host_read(uint8_t *buf, size_t max);
size_t plat_host_tx_free(void);
void plat_host_write(const uint8_t *data, size_t n);
size_t plat_plant_read(uint8_t *buf, size_t max);
void plat_plant_write(const uint8_t *data, size_t n); /* waits for room: plant frames are never dropped */
void plat_wait(uint32_t timeout_us);                  /* until input on either link or the timeout */
uint32_t plat_cycles(void);                           /* a free-running cycle count: the tick's cost */
uint32_t plat_host_overruns(void);                    /* host bytes the receive buffer lost */
uint32_t plat_stack_used(void);                       /* deepest stack use so far, bytes (0: unknown) */
void plat_config_load(fw_config_t *config);          /* the config store */

/* The mode comes from the plant's first TICK: lockstep, or realtime when it carries
 * TICK_START_REALTIME (samples before it wait in their queues). A
 * board that does not wait for the plant (the real-board image) starts realtime by itself when
 * no plant message has come this long after boot. The emulator builds (POSIX, QEMU) wait: under
 * QEMU's -icount with sleep=off board time races ahead of the wall clock, so no grace in board
 * time can be long enough. */
#define BOARD_REALTIME_GRACE_US 200000u
#define BOARD_HOST_RING 256u  /* host bytes received, not yet read by the firmware: 3 cycles' worth */
#define BOARD_IMU_QUEUE 4u     /* samples between two ticks: one in lockstep, a few in realtime */
#define BOARD_POSE_QUEUE 4u
#define BOARD_OBSTACLE_QUEUE 8u

typedef enum { BOARD_STARTING = 0, BOARD_LOCKSTEP = 1, BOARD_REALTIME = 2 } board_mode_t;

typedef struct {
    fw_t fw;
    fw_hal_t hal;
    fw_positioning_t positioning;
    board_mode_t mode;
    bool wait_for_plant; /* no realtime start without a plant message */
    uint32_t boot_us, now_us; /* the last tick's time (lockstep: the last TICK's) */
    /* host link: bytes pulled from the platform, and the firmware's read position */
    uint8_t host_ring[BOARD_HOST_RING];
    uint32_t host_rx_total, host_rx_consumed, rx_horizon;
    bool full_notified; /* lockstep: the plant knows the ring is full */
    bool cycle_counters; /* realtime: COUNTERS after every cycle's OUTPUT (the first TICK asked) */
    bool await_host;     /* realtime chosen, to start at the host's first byte (TICK_AWAIT_HOST) */
    serial_decoder_t lookahead; /* finds complete host frames for RX_FRAME */
    uint8_t lookahead_storage[AP_MAX_FRAME_SIZE + SERIAL_CHUNK];
    /* plant link */
    serial_decoder_t plant;
    uint8_t plant_storage[PL_MAX_FRAME_SIZE + SERIAL_CHUNK];
    uint8_t plant_tx_seq[PL_N_MESSAGES];
    fw_imu_sample_t imu[BOARD_IMU_QUEUE];
    fw_pose_fix_t pose[BOARD_POSE_QUEUE];
    fw_obstacle_fix_t obstacle[BOARD_OBSTACLE_QUEUE];
    uint8_t imu_head, imu_count, pose_head, pose_count, obstacle_head, obstacle_count;
    bool tick_due;       /* lockstep: a TICK was decoded, run it once this read is done */
    uint8_t tick_flags;
    uint32_t plant_rejects, tick_cycles_last, tick_cycles_max;
    uint16_t last_output_pwm[AP_N_THRUSTERS];
    uint8_t last_output_mode;
} board_t;

void board_init(board_t *b, bool wait_for_plant);
/* One pass of the main loop: read both links, tick when due, write the plant's outputs, wait. */
void board_step(board_t *b);
/* board_init, then board_step forever. */
void board_run(board_t *b, bool wait_for_plant);

#endif /* BOARD_H */
