/* Codec of the wire protocol (docs/protocol.md). */
#include "protocol/protocol.h"

#include <string.h>

#ifdef __AVR__
#include <avr/pgmspace.h>
#define CRC_TAB(i) pgm_read_word(&crc_tab[i])
#else
#define PROGMEM
#define CRC_TAB(i) crc_tab[i]
#endif

#if PROTO_MAX_PAYLOAD >= 254
#error "in-place COBS assumes a payload shorter than one COBS block"
#endif

/* Field layout lengths (bytes after version and type, before the CRC). */
#define LEN_SENSOR 17u
#define LEN_ACTUATOR 16u
#define LEN_CONFIG 7u
#define LEN_ACK 3u
#define LEN_FAULT 5u
#define HDR 2u
#define CRC_LEN 2u

/* CRC-16/CCITT-FALSE by a 256-entry table (flash on the AVR): one lookup per byte,
 * ~15 cycles against ~30 for avr-libc's _crc_xmodem_update and ~100 for the bit
 * loop. Every frame in and out pays it inside the period, so it is worth 512 B of
 * flash. Generated from the bit loop (poly 0x1021, MSB first); the golden vectors pin
 * it on both targets. */
static const uint16_t crc_tab[256] PROGMEM = {
    0x0000, 0x1021, 0x2042, 0x3063, 0x4084, 0x50A5, 0x60C6, 0x70E7,
    0x8108, 0x9129, 0xA14A, 0xB16B, 0xC18C, 0xD1AD, 0xE1CE, 0xF1EF,
    0x1231, 0x0210, 0x3273, 0x2252, 0x52B5, 0x4294, 0x72F7, 0x62D6,
    0x9339, 0x8318, 0xB37B, 0xA35A, 0xD3BD, 0xC39C, 0xF3FF, 0xE3DE,
    0x2462, 0x3443, 0x0420, 0x1401, 0x64E6, 0x74C7, 0x44A4, 0x5485,
    0xA56A, 0xB54B, 0x8528, 0x9509, 0xE5EE, 0xF5CF, 0xC5AC, 0xD58D,
    0x3653, 0x2672, 0x1611, 0x0630, 0x76D7, 0x66F6, 0x5695, 0x46B4,
    0xB75B, 0xA77A, 0x9719, 0x8738, 0xF7DF, 0xE7FE, 0xD79D, 0xC7BC,
    0x48C4, 0x58E5, 0x6886, 0x78A7, 0x0840, 0x1861, 0x2802, 0x3823,
    0xC9CC, 0xD9ED, 0xE98E, 0xF9AF, 0x8948, 0x9969, 0xA90A, 0xB92B,
    0x5AF5, 0x4AD4, 0x7AB7, 0x6A96, 0x1A71, 0x0A50, 0x3A33, 0x2A12,
    0xDBFD, 0xCBDC, 0xFBBF, 0xEB9E, 0x9B79, 0x8B58, 0xBB3B, 0xAB1A,
    0x6CA6, 0x7C87, 0x4CE4, 0x5CC5, 0x2C22, 0x3C03, 0x0C60, 0x1C41,
    0xEDAE, 0xFD8F, 0xCDEC, 0xDDCD, 0xAD2A, 0xBD0B, 0x8D68, 0x9D49,
    0x7E97, 0x6EB6, 0x5ED5, 0x4EF4, 0x3E13, 0x2E32, 0x1E51, 0x0E70,
    0xFF9F, 0xEFBE, 0xDFDD, 0xCFFC, 0xBF1B, 0xAF3A, 0x9F59, 0x8F78,
    0x9188, 0x81A9, 0xB1CA, 0xA1EB, 0xD10C, 0xC12D, 0xF14E, 0xE16F,
    0x1080, 0x00A1, 0x30C2, 0x20E3, 0x5004, 0x4025, 0x7046, 0x6067,
    0x83B9, 0x9398, 0xA3FB, 0xB3DA, 0xC33D, 0xD31C, 0xE37F, 0xF35E,
    0x02B1, 0x1290, 0x22F3, 0x32D2, 0x4235, 0x5214, 0x6277, 0x7256,
    0xB5EA, 0xA5CB, 0x95A8, 0x8589, 0xF56E, 0xE54F, 0xD52C, 0xC50D,
    0x34E2, 0x24C3, 0x14A0, 0x0481, 0x7466, 0x6447, 0x5424, 0x4405,
    0xA7DB, 0xB7FA, 0x8799, 0x97B8, 0xE75F, 0xF77E, 0xC71D, 0xD73C,
    0x26D3, 0x36F2, 0x0691, 0x16B0, 0x6657, 0x7676, 0x4615, 0x5634,
    0xD94C, 0xC96D, 0xF90E, 0xE92F, 0x99C8, 0x89E9, 0xB98A, 0xA9AB,
    0x5844, 0x4865, 0x7806, 0x6827, 0x18C0, 0x08E1, 0x3882, 0x28A3,
    0xCB7D, 0xDB5C, 0xEB3F, 0xFB1E, 0x8BF9, 0x9BD8, 0xABBB, 0xBB9A,
    0x4A75, 0x5A54, 0x6A37, 0x7A16, 0x0AF1, 0x1AD0, 0x2AB3, 0x3A92,
    0xFD2E, 0xED0F, 0xDD6C, 0xCD4D, 0xBDAA, 0xAD8B, 0x9DE8, 0x8DC9,
    0x7C26, 0x6C07, 0x5C64, 0x4C45, 0x3CA2, 0x2C83, 0x1CE0, 0x0CC1,
    0xEF1F, 0xFF3E, 0xCF5D, 0xDF7C, 0xAF9B, 0xBFBA, 0x8FD9, 0x9FF8,
    0x6E17, 0x7E36, 0x4E55, 0x5E74, 0x2E93, 0x3EB2, 0x0ED1, 0x1EF0,
};

static inline uint16_t crc_byte(uint16_t crc, uint8_t b)
{
    return (uint16_t)((uint16_t)(crc << 8) ^ CRC_TAB((uint8_t)((crc >> 8) ^ b)));
}

uint16_t proto_crc16(const uint8_t *data, uint8_t len)
{
    uint16_t crc = 0xFFFFu;
    for (const uint8_t *end = data + len; data != end; data++) crc = crc_byte(crc, *data);
    return crc;
}

/* ---- little-endian field access ------------------------------------------ */
#if defined(__BYTE_ORDER__) && __BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__
/* Both targets (AVR, x86-64/arm64 hosts) are little-endian like the wire: a field is
 * its bytes, so a copy, not a shift per byte (avr-gcc shifts 32-bit values slowly). */
static inline void put_u16(uint8_t *p, uint16_t v) { memcpy(p, &v, 2); }
static inline void put_u32(uint8_t *p, uint32_t v) { memcpy(p, &v, 4); }
static inline uint16_t get_u16(const uint8_t *p)
{
    uint16_t v;
    memcpy(&v, p, 2);
    return v;
}
static inline uint32_t get_u32(const uint8_t *p)
{
    uint32_t v;
    memcpy(&v, p, 4);
    return v;
}
#else
static void put_u16(uint8_t *p, uint16_t v)
{
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
}
static void put_u32(uint8_t *p, uint32_t v)
{
    for (uint8_t i = 0; i < 4; i++) p[i] = (uint8_t)(v >> (8u * i));
}
static uint16_t get_u16(const uint8_t *p) { return (uint16_t)(p[0] | ((uint16_t)p[1] << 8)); }
static uint32_t get_u32(const uint8_t *p)
{
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}
#endif
static inline void put_f32(uint8_t *p, float f)
{
    uint32_t v;
    memcpy(&v, &f, 4); /* both targets store IEEE-754 binary32 */
    put_u32(p, v);
}
static inline float get_f32(const uint8_t *p)
{
    uint32_t v = get_u32(p);
    float f;
    memcpy(&f, &v, 4);
    return f;
}

/* Copy a string field (length byte + chars); returns bytes written or 0 if too long. */
static uint8_t put_str(uint8_t *p, const char *s, uint8_t max)
{
    size_t n = strlen(s);
    if (n > max) return 0;
    p[0] = (uint8_t)n;
    memcpy(p + 1, s, n);
    return (uint8_t)(n + 1);
}

/* Fields of `msg` into `p`; returns their length, or -1 if not encodable. */
static int encode_fields(const proto_msg_t *msg, uint8_t *p)
{
    switch (msg->type) {
    case MSG_HELLO: {
        const proto_hello_t *h = &msg->u.hello;
        if (h->n_controllers > PROTO_CTL_MAX) return -1;
        uint8_t n = 0;
        p[n++] = h->reset_cause;
        p[n++] = h->sensor_source;
        p[n++] = h->active_controller;
        uint8_t w = put_str(p + n, h->build_id, PROTO_BUILD_ID_MAX);
        if (!w) return -1;
        n = (uint8_t)(n + w);
        p[n++] = h->n_controllers;
        for (uint8_t i = 0; i < h->n_controllers; i++) {
            p[n++] = h->controllers[i].id;
            w = put_str(p + n, h->controllers[i].name, PROTO_NAME_MAX);
            if (!w) return -1;
            n = (uint8_t)(n + w);
        }
        return n;
    }
    case MSG_SENSOR: {
        const proto_sensor_t *s = &msg->u.sensor;
        put_u16(p, s->seq);
        put_u16(p + 2, (uint16_t)s->incl_raw);
        put_u16(p + 4, (uint16_t)s->gyro_raw);
        put_u32(p + 6, (uint32_t)s->enc_raw);
        put_f32(p + 10, s->x_ref);
        p[14] = s->flags;
        put_u16(p + 15, s->flywheel_enc_raw);
        return LEN_SENSOR;
    }
    case MSG_ACTUATOR: {
        const proto_actuator_t *a = &msg->u.actuator;
        put_u16(p, a->seq);
        put_u16(p + 2, (uint16_t)a->duty_lean);
        put_u16(p + 4, (uint16_t)a->duty_drive);
        put_u16(p + 6, a->status);
        put_u32(p + 8, a->cycles);
        put_f32(p + 12, a->tau);
        return LEN_ACTUATOR;
    }
    case MSG_CONFIG: {
        const proto_config_t *c = &msg->u.config;
        p[0] = c->token;
        p[1] = c->op;
        p[2] = c->index;
        put_f32(p + 3, c->value);
        return LEN_CONFIG;
    }
    case MSG_ACK:
        p[0] = msg->u.ack.token;
        p[1] = msg->u.ack.op;
        p[2] = msg->u.ack.err;
        return LEN_ACK;
    case MSG_FAULT:
        p[0] = msg->u.fault.code;
        put_u32(p + 1, (uint32_t)msg->u.fault.detail);
        return LEN_FAULT;
    default: return -1;
    }
}

uint8_t proto_encode(const proto_msg_t *msg, uint8_t *out)
{
    /* The payload is written at out+1 and COBS-encoded in place: each zero byte
     * becomes the distance to the next zero, the first is stored at out[0]. */
    uint8_t *pl = out + 1;
    pl[0] = PROTO_VERSION;
    pl[1] = msg->type;
    int nf = encode_fields(msg, pl + HDR);
    if (nf < 0 || (unsigned)nf + HDR + CRC_LEN > PROTO_MAX_PAYLOAD) return 0;
    uint8_t n = (uint8_t)(HDR + nf);
    put_u16(pl + n, proto_crc16(pl, n));
    n = (uint8_t)(n + CRC_LEN);

    uint8_t *code_at = out, code = 1;
    for (uint8_t *q = pl, *end = pl + n; q != end; q++) {
        if (*q == 0) {
            *code_at = code;
            code_at = q;
            code = 1;
        } else {
            code++;
        }
    }
    *code_at = code;
    out[n + 1] = 0x00;
    return (uint8_t)(n + 2);
}

static int str_field(const uint8_t *p, uint8_t avail, char *dst, uint8_t max)
{
    if (avail < 1) return -1;
    uint8_t n = p[0];
    if (n > max || (uint8_t)(n + 1) > avail) return -1;
    memcpy(dst, p + 1, n);
    dst[n] = '\0';
    return n + 1;
}

static proto_err_t decode_hello(const uint8_t *p, uint8_t n, proto_hello_t *h)
{
    if (n < 5) return PROTO_ERR_LENGTH;
    h->reset_cause = p[0];
    h->sensor_source = p[1];
    h->active_controller = p[2];
    uint8_t at = 3;
    int w = str_field(p + at, (uint8_t)(n - at), h->build_id, PROTO_BUILD_ID_MAX);
    if (w < 0) return PROTO_ERR_LENGTH;
    at = (uint8_t)(at + w);
    if (at >= n) return PROTO_ERR_LENGTH;
    h->n_controllers = p[at++];
    if (h->n_controllers > PROTO_CTL_MAX) return PROTO_ERR_LENGTH;
    for (uint8_t i = 0; i < h->n_controllers; i++) {
        if (at >= n) return PROTO_ERR_LENGTH;
        h->controllers[i].id = p[at++];
        w = str_field(p + at, (uint8_t)(n - at), h->controllers[i].name, PROTO_NAME_MAX);
        if (w < 0) return PROTO_ERR_LENGTH;
        at = (uint8_t)(at + w);
    }
    return at == n ? PROTO_OK : PROTO_ERR_LENGTH;
}

proto_err_t proto_decode_frame(uint8_t *frame, uint8_t len, proto_msg_t *msg)
{
    /* COBS decode in place: the write index never passes the read index. */
    uint8_t in = 0, n = 0;
    while (in < len) {
        uint8_t code = frame[in];
        if (code == 0 || (uint16_t)in + code > len) return PROTO_ERR_COBS;
        /* pointers, not indices: this loop runs for every byte received */
        const uint8_t *src = frame + in + 1, *end = frame + in + code;
        uint8_t *dst = frame + n;
        while (src != end) *dst++ = *src++;
        n = (uint8_t)(n + code - 1u);
        in = (uint8_t)(in + code);
        if (code != 0xFF && in < len) frame[n++] = 0;
    }
    if (n < HDR + CRC_LEN) return PROTO_ERR_SHORT;
    uint8_t body = (uint8_t)(n - CRC_LEN);
    if (get_u16(frame + body) != proto_crc16(frame, body)) return PROTO_ERR_CRC;
    if (frame[0] != PROTO_VERSION) return PROTO_ERR_VERSION;

    const uint8_t *p = frame + HDR;
    uint8_t nf = (uint8_t)(body - HDR);
    msg->type = frame[1];
    switch (frame[1]) {
    case MSG_HELLO: return decode_hello(p, nf, &msg->u.hello);
    case MSG_SENSOR: {
        if (nf != LEN_SENSOR) return PROTO_ERR_LENGTH;
        proto_sensor_t *s = &msg->u.sensor;
        s->seq = get_u16(p);
        s->incl_raw = (int16_t)get_u16(p + 2);
        s->gyro_raw = (int16_t)get_u16(p + 4);
        s->enc_raw = (int32_t)get_u32(p + 6);
        s->x_ref = get_f32(p + 10);
        s->flags = p[14];
        s->flywheel_enc_raw = get_u16(p + 15);
        return PROTO_OK;
    }
    case MSG_ACTUATOR: {
        if (nf != LEN_ACTUATOR) return PROTO_ERR_LENGTH;
        proto_actuator_t *a = &msg->u.actuator;
        a->seq = get_u16(p);
        a->duty_lean = (int16_t)get_u16(p + 2);
        a->duty_drive = (int16_t)get_u16(p + 4);
        a->status = get_u16(p + 6);
        a->cycles = get_u32(p + 8);
        a->tau = get_f32(p + 12);
        return PROTO_OK;
    }
    case MSG_CONFIG:
        if (nf != LEN_CONFIG) return PROTO_ERR_LENGTH;
        msg->u.config.token = p[0];
        msg->u.config.op = p[1];
        msg->u.config.index = p[2];
        msg->u.config.value = get_f32(p + 3);
        return PROTO_OK;
    case MSG_ACK:
        if (nf != LEN_ACK) return PROTO_ERR_LENGTH;
        msg->u.ack.token = p[0];
        msg->u.ack.op = p[1];
        msg->u.ack.err = p[2];
        return PROTO_OK;
    case MSG_FAULT:
        if (nf != LEN_FAULT) return PROTO_ERR_LENGTH;
        msg->u.fault.code = p[0];
        msg->u.fault.detail = (int32_t)get_u32(p + 1);
        return PROTO_OK;
    default: return PROTO_ERR_TYPE;
    }
}

void proto_decoder_init(proto_decoder_t *d) { memset(d, 0, sizeof *d); }

static void count(proto_decoder_t *d, proto_err_t e)
{
    if (d->errors[e] != 0xFFFFu) d->errors[e]++;
}

uint16_t proto_decoder_take(proto_decoder_t *d, const uint8_t *bytes, uint16_t n, proto_msg_t *msg,
                            int *result)
{
    /* proto_decoder_feed byte for byte, with the runs between delimiters copied in
     * one loop: the per-byte call was most of a frame's receive cost on the AVR. */
    const uint8_t *p = bytes, *end = bytes + n;
    while (p != end) {
        uint8_t b = *p++;
        if (b == 0x00) {
            *result = proto_decoder_feed(d, 0x00, msg);
            if (*result != -1) return (uint16_t)(p - bytes);
            continue;
        }
        if (d->overflow) continue;
        if (d->len >= PROTO_MAX_FRAME - 1u) {
            d->overflow = 1;
            count(d, PROTO_ERR_TOO_LONG);
            *result = PROTO_ERR_TOO_LONG;
            return (uint16_t)(p - bytes);
        }
        uint8_t *dst = d->buf + d->len, *lim = d->buf + (PROTO_MAX_FRAME - 1u);
        *dst++ = b;
        while (p != end && *p != 0x00 && dst != lim) *dst++ = *p++;
        d->len = (uint8_t)(dst - d->buf);
    }
    *result = -1;
    return n;
}

int proto_decoder_feed(proto_decoder_t *d, uint8_t byte, proto_msg_t *msg)
{
    if (byte != 0x00) {
        if (d->overflow) return -1;
        if (d->len >= PROTO_MAX_FRAME - 1u) { /* the delimiter is not stored */
            d->overflow = 1;
            count(d, PROTO_ERR_TOO_LONG);
            return PROTO_ERR_TOO_LONG;
        }
        d->buf[d->len++] = byte;
        return -1;
    }
    uint8_t len = d->len;
    d->len = 0;
    if (d->overflow) {
        d->overflow = 0;
        return -1; /* already counted when it overflowed */
    }
    if (len == 0) return -1; /* back-to-back delimiters: idle line or resync */
    proto_err_t e = proto_decode_frame(d->buf, len, msg);
    if (e != PROTO_OK) {
        count(d, e);
        return e;
    }
    d->frames++;
    return PROTO_OK;
}
