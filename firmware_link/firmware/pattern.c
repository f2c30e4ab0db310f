/* IAMSAR patterns in integer millimetres; see PROTOCOL.md section 5 and patterns.py. */
#include "pattern.h"

/* atan(2^-i) in units of 0.1 urad */
static const int32_t ATAN_TAB[] = {
    7853982, 4636476, 2449787, 1243550, 624188, 312398, 156237, 78123, 39062, 19531,
    9766, 4883, 2441, 1221, 610, 305, 153, 76, 38, 19, 10, 5, 2, 1};
#define CORDIC_N 24
#define CORDIC_K_Q28 163008219L /* 0.6072529350088813 * 2^28 */
#define HALF_PI (ANG_PI / 2)

int32_t ang_wrap(int32_t a) {
    while (a > ANG_PI) a -= 2 * ANG_PI;
    while (a < -ANG_PI) a += 2 * ANG_PI;
    return a;
}

void cordic_cossin(int32_t a, int32_t *c, int32_t *s) {
    int8_t neg = 0;
    a = ang_wrap(a);
    if (a > HALF_PI) { a -= ANG_PI; neg = 1; }
    else if (a < -HALF_PI) { a += ANG_PI; neg = 1; }
    int32_t x = CORDIC_K_Q28, y = 0, z = a;
    for (uint8_t i = 0; i < CORDIC_N; i++) {
        int32_t dx = x >> i, dy = y >> i;
        if (z >= 0) { x -= dy; y += dx; z -= ATAN_TAB[i]; }
        else { x += dy; y -= dx; z += ATAN_TAB[i]; }
    }
    *c = neg ? -x : x;
    *s = neg ? -y : y;
}

int32_t cordic_atan2(int32_t y, int32_t x, int32_t *mag) {
    /* |x|, |y| < 2^28 */
    int32_t z = 0;
    if (x == 0 && y == 0) { if (mag) *mag = 0; return 0; }
    if (x < 0) { /* rotate by pi into the right half plane */
        x = -x; y = -y; z = ANG_PI;
    }
    /* normalise small vectors up so the shifts below keep their precision */
    uint8_t up = 0;
    int32_t big = x > (y < 0 ? -y : y) ? x : (y < 0 ? -y : y);
    while (big < (1L << 27)) { big <<= 1; up++; }
    x <<= up; y *= (int32_t)1 << up;
    for (uint8_t i = 0; i < CORDIC_N; i++) {
        int32_t dx = x >> i, dy = y >> i;
        if (y > 0) { x += dy; y -= dx; z += ATAN_TAB[i]; }
        else { x -= dy; y += dx; z -= ATAN_TAB[i]; }
    }
    if (mag) *mag = (int32_t)(((int64_t)x * CORDIC_K_Q28 + ((int64_t)1 << (27 + up))) >> (28 + up));
    return ang_wrap(z);
}

int pattern_init(pattern_t *p) {
    if (p->spacing_mm < 10 || p->speed_mm_s < 10 || p->speed_mm_s > 3000) return -1;
    switch (p->kind) {
    case 1:
        if (p->legs < 1) return -1;
        p->n_legs = p->legs;
        return 0;
    case 2:
        if (p->legs > 18) return -1;
        p->n_legs = p->legs ? p->legs : 9;
        return 0;
    case 3: {
        uint32_t s = p->spacing_mm;
        if (p->area_length_mm < s || p->area_width_mm < s) return -1;
        if (p->area_length_mm > 1000000UL || p->area_width_mm > 1000000UL) return -1;
        uint32_t lanes = p->area_width_mm / s;
        uint32_t total = 2 * lanes;
        if (total > 255) total = 255; /* the leg counter is one byte */
        if (p->legs && p->legs < total) total = p->legs;
        p->n_legs = (uint8_t)total;
        return 0;
    }
    default:
        return -1;
    }
}

/* Sector vertex bearings in degrees (from +u, CCW); 999 = the datum. */
static const int16_t SECTOR_BEARING[9] = {0, -60, 999, 120, 60, 999, -120, 180, 999};

static int32_t round_q(int64_t v, uint8_t shift) {
    return (int32_t)((v + ((int64_t)1 << (shift - 1))) >> shift);
}

void pattern_waypoint(const pattern_t *p, uint8_t i, int32_t *x, int32_t *y) {
    int32_t c, s;
    int32_t h = (int32_t)p->heading_mrad * ANG_PER_MRAD;
    /* local point in half millimetres (u forward, v left) */
    int64_t u2 = 0, v2 = 0;
    if (i == 0) { *x = p->ox_mm; *y = p->oy_mm; return; }
    if (p->kind == 2) {
        uint8_t k = (uint8_t)(i - 1);
        int16_t b = SECTOR_BEARING[k % 9];
        if (b == 999) { *x = p->ox_mm; *y = p->oy_mm; return; }
        int32_t deg = b - (k >= 9 ? 30 : 0);
        /* deg * pi / 180 in angle units, exactly rounded */
        int32_t a = (int32_t)(((int64_t)deg * 2 * ANG_PI + 180) / 360);
        cordic_cossin(h + a, &c, &s);
        *x = p->ox_mm + round_q((int64_t)p->spacing_mm * c, 28);
        *y = p->oy_mm + round_q((int64_t)p->spacing_mm * s, 28);
        return;
    }
    if (p->kind == 1) {
        /* corner after leg k: sum of legs; directions +u, -v, -u, +v */
        int64_t S2 = 2 * (int64_t)p->spacing_mm;
        for (uint8_t k = 0; k < i; k++) {
            int64_t n = (k / 2 + 1) * S2;
            switch (k & 3) {
            case 0: u2 += n; break;
            case 1: v2 -= n; break;
            case 2: u2 -= n; break;
            default: v2 += n; break;
            }
        }
    } else {
        int64_t S = p->spacing_mm, L2 = 2 * (int64_t)p->area_length_mm;
        uint8_t k = (uint8_t)(i - 1), lane = k / 2;
        int64_t near2 = S, far2 = L2 - S;
        v2 = -(S + 2 * S * lane);
        int8_t first = (k & 1) == 0;
        if (lane & 1) first = !first;
        u2 = first ? near2 : far2;
    }
    cordic_cossin(h, &c, &s);
    *x = p->ox_mm + round_q(u2 * c - v2 * s, 29);
    *y = p->oy_mm + round_q(u2 * s + v2 * c, 29);
}
