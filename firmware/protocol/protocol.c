/* Codec of the wire protocol (docs/protocol.md). */
#include "protocol/protocol.h"

#include <string.h>

#ifdef __AVR__
#include <util/crc16.h>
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

uint16_t proto_crc16(const uint8_t *data, uint8_t len)
{
    uint16_t crc = 0xFFFFu;
#ifdef __AVR__
    /* avr-libc's _crc_xmodem_update is the same polynomial (0x1021, MSB first) in a
     * few inline instructions per byte, against ~100 cycles per byte for the bit loop
     * (~2 k per frame, paid inside the control period when a SENSOR frame lands at
     * the tick); seeded with 0xFFFF it is CRC-16/CCITT-FALSE. */
    for (uint8_t i = 0; i < len; i++) crc = _crc_xmodem_update(crc, data[i]);
#else
    for (uint8_t i = 0; i < len; i++) {
        crc ^= (uint16_t)((uint16_t)data[i] << 8);
        for (uint8_t b = 0; b < 8; b++)
            crc = (crc & 0x8000u) ? (uint16_t)((crc << 1) ^ 0x1021u) : (uint16_t)(crc << 1);
    }
#endif
    return crc;
}

/* ---- little-endian field access ------------------------------------------ */
static void put_u16(uint8_t *p, uint16_t v)
{
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
}
static void put_u32(uint8_t *p, uint32_t v)
{
    for (uint8_t i = 0; i < 4; i++) p[i] = (uint8_t)(v >> (8u * i));
}
static void put_f32(uint8_t *p, float f)
{
    uint32_t v;
    memcpy(&v, &f, 4); /* both targets store IEEE-754 binary32 */
    put_u32(p, v);
}
static uint16_t get_u16(const uint8_t *p) { return (uint16_t)(p[0] | ((uint16_t)p[1] << 8)); }
static uint32_t get_u32(const uint8_t *p)
{
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}
static float get_f32(const uint8_t *p)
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

    uint8_t code_at = 0, code = 1;
    for (uint8_t i = 1; i <= n; i++) {
        if (out[i] == 0) {
            out[code_at] = code;
            code_at = i;
            code = 1;
        } else {
            code++;
        }
    }
    out[code_at] = code;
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
        for (uint8_t k = 1; k < code; k++) frame[n++] = frame[in + k];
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
