/* Wire format of the stereotrav base link (PROTOCOL.md): CRC-16/CCITT-FALSE and COBS.
 * Portable C99: compiled for the ATmega328P and, for the tests, for the host. */
#ifndef LINK_PROTO_H
#define LINK_PROTO_H
#include <stdint.h>
#include <stddef.h>

#define LINK_VERSION 1
#define LINK_MAX_PAYLOAD 60
#define LINK_MAX_BODY (LINK_MAX_PAYLOAD + 4)
#define LINK_MAX_ENCODED (LINK_MAX_BODY + 1)

enum { T_HELLO = 0x01, T_HEARTBEAT, T_ARM, T_STOP, T_GO, T_SEARCH, T_DRIVE, T_SET_PARAM,
       T_GET_PARAM, T_GET_STATUS, T_SET_HEADING, T_ACK = 0x80, T_STATUS = 0x81, T_BOOT = 0x82 };
enum { ST_FAILSAFE = 0, ST_IDLE, ST_DRIVING, ST_SEARCHING, ST_PAUSED };
enum { R_OK = 0, R_NOT_ARMED, R_NO_PATTERN, R_BAD_LENGTH, R_BAD_VALUE, R_UNKNOWN_TYPE,
       R_UNKNOWN_PARAM, R_BAD_VERSION, R_NOT_STOPPED };
enum { F_DEADMAN = 0x01, F_TTL_EXPIRED = 0x02, F_BOOT = 0x04, F_LOW_BATTERY = 0x08,
       F_RX_OVERFLOW = 0x10, F_PATTERN_DONE = 0x20 };
/* decode results */
enum { D_OK = 0, D_COBS = 1, D_LENGTH = 2, D_CRC = 3 };

uint16_t link_crc16(const uint8_t *data, size_t n);
/* Encode n bytes into out (room for n + n/254 + 1); returns the encoded length. */
size_t link_cobs_encode(const uint8_t *in, size_t n, uint8_t *out);
/* Decode in place-safe (out may equal in); returns decoded length or -1 on a COBS error. */
int link_cobs_decode(const uint8_t *in, size_t n, uint8_t *out);
/* Check one encoded frame (no delimiter). On D_OK, body[0..*body_len) holds type, seq, payload
 * (CRC stripped). body needs LINK_MAX_BODY bytes. */
int link_decode_frame(const uint8_t *enc, size_t n, uint8_t *body, uint8_t *body_len);
/* Build a frame (with the 0x00 delimiter) into out (LINK_MAX_ENCODED + 1 bytes); returns its length. */
size_t link_encode_frame(uint8_t type, uint8_t seq, const uint8_t *payload, uint8_t n, uint8_t *out);

static inline int16_t rd_i16(const uint8_t *p) { return (int16_t)(p[0] | ((uint16_t)p[1] << 8)); }
static inline uint16_t rd_u16(const uint8_t *p) { return (uint16_t)(p[0] | ((uint16_t)p[1] << 8)); }
static inline uint32_t rd_u32(const uint8_t *p) {
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}
static inline void wr_u16(uint8_t *p, uint16_t v) { p[0] = (uint8_t)v; p[1] = (uint8_t)(v >> 8); }
static inline void wr_u32(uint8_t *p, uint32_t v) {
    p[0] = (uint8_t)v; p[1] = (uint8_t)(v >> 8); p[2] = (uint8_t)(v >> 16); p[3] = (uint8_t)(v >> 24);
}
#endif
