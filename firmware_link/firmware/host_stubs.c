/* Host build of the base core (for ctypes tests): collects transmitted bytes in a buffer. */
#include "base.h"

static uint8_t out_buf[4096];
static size_t out_len;
static int16_t motor_v, motor_w;

void base_tx(const uint8_t *data, size_t n) {
    for (size_t i = 0; i < n && out_len < sizeof(out_buf); i++) out_buf[out_len++] = data[i];
}
void base_motors(int16_t v, int16_t w) { motor_v = v; motor_w = w; }
uint8_t base_read_encoders(int32_t *l, int32_t *r) { *l = *r = 0; return 0; } /* dead reckoning */

size_t host_take_output(uint8_t *dst, size_t cap) {
    size_t n = out_len < cap ? out_len : cap;
    for (size_t i = 0; i < n; i++) dst[i] = out_buf[i];
    out_len = 0;
    return n;
}
size_t host_base_size(void) { return sizeof(base_t); }
int16_t host_motor_v(void) { return motor_v; }

/* Feed a whole buffer (fuzz tests: one ctypes call instead of one per byte). */
void host_feed(base_t *b, const uint8_t *data, size_t n, uint32_t now_ms) {
    for (size_t i = 0; i < n; i++) base_rx_byte(b, data[i], now_ms);
}
uint16_t host_crc_errors(const base_t *b) { return b->crc_errors; }
uint16_t host_rx_frames(const base_t *b) { return b->rx_frames; }
