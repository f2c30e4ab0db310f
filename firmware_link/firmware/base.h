/* The base's protocol state machine, pattern executor and dead-reckoning odometry
 * (PROTOCOL.md section 4). Portable: the platform supplies base_tx() and base_motors(). */
#ifndef BASE_H
#define BASE_H
#include <stdint.h>
#include <stddef.h>
#include "link_proto.h"
#include "pattern.h"

#define N_PARAMS 7
#define CONTROL_MS 10
#define DEDUP_DEPTH 4

typedef struct {
    /* receive accumulator */
    uint8_t rx[LINK_MAX_ENCODED];
    uint8_t rx_len;
    uint8_t rx_over;
    /* duplicate detection: the last DEDUP_DEPTH CRC-valid bodies and their ACKs */
    uint8_t last_body[DEDUP_DEPTH][LINK_MAX_BODY];
    uint8_t last_len[DEDUP_DEPTH];   /* 0 = empty slot */
    uint8_t last_ack[DEDUP_DEPTH][8];
    uint8_t last_next;
    /* state */
    uint8_t state, faults, tx_seq, reset_cause;
    uint16_t rx_frames, crc_errors;
    int32_t params[N_PARAMS + 1];
    uint32_t boot_id, boot_ms, last_valid_ms, drive_until_ms, last_status_ms, last_control_ms;
    /* motion */
    int16_t v_cmd, w_cmd, v_target, w_target;  /* mm/s, mrad/s */
    int32_t x_um, y_um, heading;                /* heading in 0.1 urad */
    /* pattern */
    pattern_t pat;
    uint8_t have_pattern, leg;
    int32_t ax, ay, bx, by, seg_mm;             /* current leg, mm */
    uint16_t battery_mv;
} base_t;

/* Supplied by the platform. */
void base_tx(const uint8_t *data, size_t n);
void base_motors(int16_t v_mm_s, int16_t w_mrad_s);
/* Wheel travel since the last call, micrometres; returns 0 if the platform has no encoders
 * (then odometry dead-reckons the commanded velocities). */
uint8_t base_read_encoders(int32_t *left_um, int32_t *right_um);

void base_init(base_t *b, uint32_t boot_id, uint8_t reset_cause, uint32_t now_ms);
void base_rx_byte(base_t *b, uint8_t byte, uint32_t now_ms);
void base_tick(base_t *b, uint32_t now_ms);   /* call at least every 5 ms */
void base_note_rx_overflow(base_t *b);
#endif
