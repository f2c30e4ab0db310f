/* CRC-16/CCITT-FALSE and COBS for the base link; see PROTOCOL.md section 2. */
#include "link_proto.h"

uint16_t link_crc16(const uint8_t *data, size_t n) {
    uint16_t crc = 0xFFFF;
    while (n--) {
        crc ^= (uint16_t)(*data++) << 8;
        for (uint8_t i = 0; i < 8; i++) crc = (crc & 0x8000) ? (uint16_t)((crc << 1) ^ 0x1021) : (uint16_t)(crc << 1);
    }
    return crc;
}

size_t link_cobs_encode(const uint8_t *in, size_t n, uint8_t *out) {
    size_t code_at = 0, o = 1;
    uint8_t code = 1;
    for (size_t i = 0; i < n; i++) {
        if (in[i] == 0) {
            out[code_at] = code; code_at = o++; code = 1;
        } else {
            out[o++] = in[i];
            if (++code == 0xFF) { out[code_at] = code; code_at = o++; code = 1; }
        }
    }
    out[code_at] = code;
    return o;
}

int link_cobs_decode(const uint8_t *in, size_t n, uint8_t *out) {
    size_t i = 0, o = 0;
    while (i < n) {
        uint8_t code = in[i];
        if (code == 0 || i + code > n) return -1;
        for (uint8_t k = 1; k < code; k++) {
            uint8_t b = in[i + k];
            if (b == 0) return -1;
            out[o++] = b;
        }
        i += code;
        if (code != 0xFF && i < n) out[o++] = 0;
    }
    return (int)o;
}

int link_decode_frame(const uint8_t *enc, size_t n, uint8_t *body, uint8_t *body_len) {
    if (n > LINK_MAX_ENCODED) return D_LENGTH;
    int len = link_cobs_decode(enc, n, body);
    if (len < 0) return D_COBS;
    if (len < 4 || len > LINK_MAX_BODY) return D_LENGTH;
    uint16_t want = rd_u16(body + len - 2);
    if (want != link_crc16(body, (size_t)len - 2)) return D_CRC;
    *body_len = (uint8_t)(len - 2);
    return D_OK;
}

size_t link_encode_frame(uint8_t type, uint8_t seq, const uint8_t *payload, uint8_t n, uint8_t *out) {
    uint8_t body[LINK_MAX_BODY];
    if (n > LINK_MAX_PAYLOAD) n = LINK_MAX_PAYLOAD;
    body[0] = type; body[1] = seq;
    for (uint8_t i = 0; i < n; i++) body[2 + i] = payload[i];
    wr_u16(body + 2 + n, link_crc16(body, (size_t)n + 2));
    size_t len = link_cobs_encode(body, (size_t)n + 4, out);
    out[len++] = 0;
    return len;
}
