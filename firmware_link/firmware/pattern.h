/* Integer search-pattern geometry and fixed-point trigonometry (CORDIC), mirroring
 * firmware_link/patterns.py; checked against vectors/pattern_vectors.json within 2 mm. */
#ifndef PATTERN_H
#define PATTERN_H
#include <stdint.h>

/* Angles: int32 in units of 0.1 microradian (ANG_PI = pi). */
#define ANG_PER_MRAD 10000L
#define ANG_PI 31415927L
#define Q28 (1L << 28)

typedef struct {
    uint8_t kind;            /* 1 expanding square, 2 sector, 3 parallel track */
    uint16_t spacing_mm;
    uint8_t legs;            /* requested (0 = natural) */
    uint16_t speed_mm_s;
    int16_t heading_mrad;
    uint32_t area_length_mm, area_width_mm;
    uint8_t n_legs;          /* resolved number of legs */
    int32_t ox_mm, oy_mm;    /* origin */
} pattern_t;

int32_t ang_wrap(int32_t a);
/* cos and sin of angle a (any int32) in Q28. */
void cordic_cossin(int32_t a, int32_t *c, int32_t *s);
/* atan2(y, x) in angle units and the magnitude (same units as x, y; |x|,|y| < 2^28). */
int32_t cordic_atan2(int32_t y, int32_t x, int32_t *mag);
/* Validate and resolve n_legs; returns 0 if the pattern is valid. */
int pattern_init(pattern_t *p);
/* Waypoint i (0..n_legs) in mm, odometry frame. */
void pattern_waypoint(const pattern_t *p, uint8_t i, int32_t *x, int32_t *y);
#endif
