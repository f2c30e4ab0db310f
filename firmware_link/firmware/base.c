/* Base state machine: mirrors firmware_link/simbase.py (BaseCore). Integer arithmetic only. */
#include "base.h"

enum { P_DEADMAN = 1, P_MAX_SPEED, P_MAX_ANGULAR, P_MAX_ACCEL, P_STATUS_PERIOD, P_MAX_TTL,
       P_WHEEL_BASE };
static const int32_t PARAM_DEF[N_PARAMS + 1] = {0, 400, 1000, 2000, 1500, 50, 1000, 200};
static const int32_t PARAM_MIN[N_PARAMS + 1] = {0, 50, 0, 0, 100, 50, 50, 50};
static const int32_t PARAM_MAX[N_PARAMS + 1] = {0, 5000, 3000, 6000, 10000, 100, 5000, 2000};

#define ARRIVE_MM 20
#define HEADING_MAX_MRAD 3142 /* SET_HEADING's range: -pi..pi in whole mrad */
#define TURN_IN_PLACE (150L * ANG_PER_MRAD) /* 0.15 rad */

static int32_t clamp32(int32_t v, int32_t lim) { return v > lim ? lim : (v < -lim ? -lim : v); }

static void send(base_t *b, uint8_t type, const uint8_t *payload, uint8_t n) {
    uint8_t out[LINK_MAX_ENCODED + 1];
    size_t len = link_encode_frame(type, b->tx_seq++, payload, n, out);
    base_tx(out, len);
}

static void halt(base_t *b) {
    b->v_cmd = b->w_cmd = b->v_target = b->w_target = 0;
    base_motors(0, 0);
}

static uint8_t pattern_pending(const base_t *b) { return b->have_pattern && b->leg < b->pat.n_legs; }
static uint8_t stopped_state(const base_t *b) { return pattern_pending(b) ? ST_PAUSED : ST_IDLE; }

static void load_leg(base_t *b) {
    if (!pattern_pending(b)) return;
    pattern_waypoint(&b->pat, b->leg, &b->ax, &b->ay);
    pattern_waypoint(&b->pat, (uint8_t)(b->leg + 1), &b->bx, &b->by);
    int32_t mag;
    cordic_atan2(b->by - b->ay, b->bx - b->ax, &mag);
    b->seg_mm = mag;
}

static int32_t x_mm(const base_t *b) { return b->x_um >= 0 ? (b->x_um + 500) / 1000 : -((-b->x_um + 500) / 1000); }
static int32_t y_mm(const base_t *b) { return b->y_um >= 0 ? (b->y_um + 500) / 1000 : -((-b->y_um + 500) / 1000); }

static int32_t along_mm(const base_t *b) {
    if (!pattern_pending(b) || b->seg_mm == 0) return 0;
    int64_t lx = b->bx - b->ax, ly = b->by - b->ay;
    int64_t px = x_mm(b) - b->ax, py = y_mm(b) - b->ay;
    return (int32_t)((px * lx + py * ly) / b->seg_mm);
}

static int16_t heading_mrad(const base_t *b) {
    int32_t h = ang_wrap(b->heading);
    return (int16_t)(h >= 0 ? (h + ANG_PER_MRAD / 2) / ANG_PER_MRAD : -((-h + ANG_PER_MRAD / 2) / ANG_PER_MRAD));
}

static void send_status(base_t *b, uint32_t now) {
    uint8_t p[36];
    p[0] = b->state; p[1] = b->faults;
    wr_u16(p + 2, b->rx_frames); wr_u16(p + 4, b->crc_errors);
    wr_u32(p + 6, (uint32_t)x_mm(b)); wr_u32(p + 10, (uint32_t)y_mm(b));
    wr_u16(p + 14, (uint16_t)heading_mrad(b));
    wr_u16(p + 16, (uint16_t)b->v_cmd); wr_u16(p + 18, (uint16_t)b->w_cmd);
    p[20] = b->have_pattern ? b->leg : 0;
    p[21] = b->have_pattern ? b->pat.n_legs : 0;
    wr_u32(p + 22, (uint32_t)along_mm(b));
    wr_u16(p + 26, b->battery_mv);
    wr_u32(p + 28, b->boot_id);
    wr_u32(p + 32, now - b->boot_ms);
    send(b, T_STATUS, p, 36);
}

void base_init(base_t *b, uint32_t boot_id, uint8_t reset_cause, uint32_t now) {
    uint8_t *raw = (uint8_t *)b;
    for (size_t i = 0; i < sizeof(*b); i++) raw[i] = 0;
    for (uint8_t i = 0; i <= N_PARAMS; i++) b->params[i] = PARAM_DEF[i];
    b->state = ST_FAILSAFE;
    b->faults = F_BOOT;
    b->boot_id = boot_id;
    b->reset_cause = reset_cause;
    b->boot_ms = b->last_valid_ms = b->last_status_ms = b->last_control_ms = now;
    halt(b);
    uint8_t p[7];
    p[0] = LINK_VERSION; wr_u32(p + 1, boot_id); p[5] = b->state; p[6] = reset_cause;
    send(b, T_BOOT, p, 7);
}

void base_note_rx_overflow(base_t *b) { b->faults |= F_RX_OVERFLOW; }

/* payload sizes of host messages, index = type */
static const int8_t PAYLOAD_LEN[12] = {-1, 1, 0, 0, 0, 0, 16, 6, 5, 1, 0, 2};

static uint8_t execute(base_t *b, const uint8_t *body, uint8_t len, uint32_t now, int32_t *value) {
    uint8_t type = body[0];
    const uint8_t *pl = body + 2;
    uint8_t n = (uint8_t)(len - 2);
    *value = 0;
    if (type == 0 || type > T_SET_HEADING) return R_UNKNOWN_TYPE;
    if (PAYLOAD_LEN[type] != n) return R_BAD_LENGTH;
    switch (type) {
    case T_HELLO:
        *value = (int32_t)b->boot_id;
        return pl[0] == LINK_VERSION ? R_OK : R_BAD_VERSION;
    case T_HEARTBEAT:
    case T_GET_STATUS:
        return R_OK;
    case T_STOP:
        halt(b);
        if (b->state == ST_DRIVING || b->state == ST_SEARCHING) b->state = stopped_state(b);
        return R_OK;
    case T_ARM:
        if (b->state == ST_FAILSAFE) b->state = stopped_state(b);
        b->faults &= (uint8_t)~(F_DEADMAN | F_BOOT | F_TTL_EXPIRED);
        return R_OK;
    case T_SET_PARAM: {
        uint8_t id = pl[0];
        int32_t v = (int32_t)rd_u32(pl + 1);
        if (id < 1 || id > N_PARAMS) return R_UNKNOWN_PARAM;
        if (v < PARAM_MIN[id] || v > PARAM_MAX[id]) { *value = b->params[id]; return R_BAD_VALUE; }
        b->params[id] = v;
        *value = v;
        return R_OK;
    }
    case T_GET_PARAM:
        if (pl[0] < 1 || pl[0] > N_PARAMS) return R_UNKNOWN_PARAM;
        *value = b->params[pl[0]];
        return R_OK;
    default:
        break;
    }
    if (b->state == ST_FAILSAFE) return R_NOT_ARMED;
    if (type == T_DRIVE) {
        uint16_t ttl = rd_u16(pl + 4);
        if (ttl == 0) return R_BAD_VALUE;
        if (ttl > b->params[P_MAX_TTL]) ttl = (uint16_t)b->params[P_MAX_TTL];
        b->v_target = (int16_t)clamp32(rd_i16(pl), b->params[P_MAX_SPEED]);
        b->w_target = (int16_t)clamp32(rd_i16(pl + 2), b->params[P_MAX_ANGULAR]);
        b->drive_until_ms = now + ttl;
        b->faults &= (uint8_t)~F_TTL_EXPIRED;
        b->state = ST_DRIVING;
        return R_OK;
    }
    if (type == T_SEARCH) {
        pattern_t p;
        p.kind = pl[0]; p.spacing_mm = rd_u16(pl + 1); p.legs = pl[3];
        p.speed_mm_s = rd_u16(pl + 4); p.heading_mrad = rd_i16(pl + 6);
        p.area_length_mm = rd_u32(pl + 8); p.area_width_mm = rd_u32(pl + 12);
        if (pattern_init(&p) != 0) return R_BAD_VALUE;
        halt(b);
        p.ox_mm = x_mm(b); p.oy_mm = y_mm(b);
        b->pat = p;
        b->have_pattern = 1;
        b->leg = 0;
        load_leg(b);
        b->faults &= (uint8_t)~(F_PATTERN_DONE | F_TTL_EXPIRED);
        b->state = ST_PAUSED;
        *value = p.n_legs;
        return R_OK;
    }
    if (type == T_SET_HEADING) { /* the odometry's heading, only while stopped; x, y kept */
        int16_t h = rd_i16(pl);
        if (b->state == ST_DRIVING || b->state == ST_SEARCHING) return R_NOT_STOPPED;
        if (h > HEADING_MAX_MRAD || h < -HEADING_MAX_MRAD) return R_BAD_VALUE;
        b->heading = ang_wrap((int32_t)h * ANG_PER_MRAD);
        *value = h;
        return R_OK;
    }
    /* T_GO */
    if (!pattern_pending(b)) return R_NO_PATTERN;
    b->state = ST_SEARCHING;
    return R_OK;
}

static void check_deadlines(base_t *b, uint32_t now);

static void handle(base_t *b, const uint8_t *body, uint8_t len, uint32_t now) {
    check_deadlines(b, now); /* a frame arriving after a deadline does not undo it */
    b->rx_frames++;
    b->last_valid_ms = now;
    for (uint8_t k = 0; k < DEDUP_DEPTH; k++) {
        uint8_t same = b->last_len[k] == len;
        for (uint8_t i = 0; same && i < len; i++) same = body[i] == b->last_body[k][i];
        if (same) { /* a retry: acknowledge again, do not execute */
            send(b, T_ACK, b->last_ack[k], 8);
            if (body[0] == T_GET_STATUS && b->last_ack[k][2] == R_OK) send_status(b, now);
            return;
        }
    }
    int32_t value;
    uint8_t result = execute(b, body, len, now, &value);
    uint8_t *ack = b->last_ack[b->last_next];
    ack[0] = body[1]; ack[1] = body[0]; ack[2] = result; ack[3] = b->state;
    wr_u32(ack + 4, (uint32_t)value);
    for (uint8_t i = 0; i < len; i++) b->last_body[b->last_next][i] = body[i];
    b->last_len[b->last_next] = len;
    b->last_next = (uint8_t)((b->last_next + 1) % DEDUP_DEPTH);
    send(b, T_ACK, ack, 8);
    if (body[0] == T_GET_STATUS && result == R_OK) send_status(b, now);
}

void base_rx_byte(base_t *b, uint8_t byte, uint32_t now) {
    if (byte != 0) {
        if (b->rx_len < LINK_MAX_ENCODED) b->rx[b->rx_len++] = byte;
        else b->rx_over = 1;
        return;
    }
    if (b->rx_len == 0 && !b->rx_over) return; /* empty frame */
    uint8_t body[LINK_MAX_BODY], blen;
    if (b->rx_over || link_decode_frame(b->rx, b->rx_len, body, &blen) != D_OK) b->crc_errors++;
    else handle(b, body, blen, now);
    b->rx_len = 0;
    b->rx_over = 0;
}

static void executor(base_t *b) {
    int32_t px = x_mm(b), py = y_mm(b);
    while (pattern_pending(b)) {
        int32_t dist;
        int32_t bearing = cordic_atan2(b->by - py, b->bx - px, &dist);
        if (dist < ARRIVE_MM || (b->seg_mm > 0 && along_mm(b) >= b->seg_mm)) {
            b->leg++;
            load_leg(b);
            continue;
        }
        int32_t err = ang_wrap(bearing - b->heading);
        /* w = 5 * err (rad/s) -> mrad/s = 5 * err / ANG_PER_MRAD */
        int32_t w = clamp32((int32_t)(((int64_t)err * 5) / ANG_PER_MRAD), b->params[P_MAX_ANGULAR]);
        int32_t v = 0;
        if (err <= TURN_IN_PLACE && err >= -TURN_IN_PLACE) {
            v = b->pat.speed_mm_s;
            if (v > b->params[P_MAX_SPEED]) v = b->params[P_MAX_SPEED];
            int32_t slow = dist * 4;
            if (v > slow) v = slow;
        }
        b->v_target = (int16_t)v;
        b->w_target = (int16_t)w;
        return;
    }
    b->v_target = b->w_target = 0;
}

static void control(base_t *b) {
    /* 10 ms step: ramp the command, then integrate odometry (midpoint heading) */
    if (b->state == ST_DRIVING || b->state == ST_SEARCHING) {
        int32_t a = b->params[P_MAX_ACCEL] * CONTROL_MS / 1000;
        int32_t aw = b->params[P_MAX_ACCEL] * 2 * CONTROL_MS / b->params[P_WHEEL_BASE];
        if (a < 1) a = 1;
        if (aw < 1) aw = 1;
        b->v_cmd = (int16_t)(b->v_cmd + clamp32((int32_t)b->v_target - b->v_cmd, a));
        b->w_cmd = (int16_t)(b->w_cmd + clamp32((int32_t)b->w_target - b->w_cmd, aw));
        base_motors(b->v_cmd, b->w_cmd);
    }
    int32_t dl, dr, dth, d_um;
    if (base_read_encoders(&dl, &dr)) {
        /* wheel odometry: d = (l + r) / 2, dtheta = (r - l) / wheel_base (0.1 urad units) */
        d_um = (dl + dr) / 2;
        dth = (int32_t)(((int64_t)(dr - dl) * 10000) / b->params[P_WHEEL_BASE]);
    } else {
        dth = (int32_t)b->w_cmd * CONTROL_MS * 10; /* mrad/s * ms = urad; x10 -> 0.1 urad */
        d_um = (int32_t)b->v_cmd * CONTROL_MS;     /* mm/s * ms = um */
    }
    if (d_um != 0) {
        int32_t c, s;
        cordic_cossin(b->heading + dth / 2, &c, &s);
        b->x_um += (int32_t)(((int64_t)d_um * c + (1L << 27)) >> 28);
        b->y_um += (int32_t)(((int64_t)d_um * s + (1L << 27)) >> 28);
    }
    b->heading = ang_wrap(b->heading + dth);
}

static void check_deadlines(base_t *b, uint32_t now) {
    if (b->state != ST_FAILSAFE && (uint32_t)(now - b->last_valid_ms) > (uint32_t)b->params[P_DEADMAN]) {
        halt(b);
        b->state = ST_FAILSAFE;
        b->faults |= F_DEADMAN;
    }
    if (b->state == ST_DRIVING && (int32_t)(now - b->drive_until_ms) >= 0) {
        halt(b);
        b->faults |= F_TTL_EXPIRED;
        b->state = stopped_state(b);
    }
}

void base_tick(base_t *b, uint32_t now) {
    check_deadlines(b, now);
    while ((uint32_t)(now - b->last_control_ms) >= CONTROL_MS) {
        b->last_control_ms += CONTROL_MS;
        if (b->state == ST_SEARCHING) {
            executor(b);
            if (!pattern_pending(b)) {
                halt(b);
                b->faults |= F_PATTERN_DONE;
                b->state = ST_IDLE;
            }
        }
        control(b);
    }
    if ((uint32_t)(now - b->last_status_ms) >= (uint32_t)b->params[P_STATUS_PERIOD]) {
        b->last_status_ms = now;
        send_status(b, now);
    }
}
