/* Codec of the wire protocol (docs/protocol.md). */
#include "protocol/protocol.h"

#include <stddef.h>
#include <string.h>

#ifdef __AVR__
#include <avr/pgmspace.h>
#endif

#if PROTO_MAX_PAYLOAD >= 254
#error "in-place COBS assumes a payload shorter than one COBS block"
#endif

/* Field layout lengths (bytes after version and type, before the CRC). */
#define LEN_SENSOR 17u
#define LEN_ACTUATOR 18u
#define LEN_CONFIG 7u
#define LEN_ACK 3u
#define LEN_FAULT 5u
#define HDR 2u
#define CRC_LEN 2u

/* CRC-16/CCITT-FALSE by a 256-entry table (flash on the AVR). Every frame in and
 * out pays it inside the period, so it is worth the flash. Generated from the bit
 * loop (poly 0x1021, MSB first); the golden vectors pin it on both targets. */
#define CRC_TABLE(X) \
    X(0x0000) X(0x1021) X(0x2042) X(0x3063) X(0x4084) X(0x50A5) X(0x60C6) X(0x70E7) \
    X(0x8108) X(0x9129) X(0xA14A) X(0xB16B) X(0xC18C) X(0xD1AD) X(0xE1CE) X(0xF1EF) \
    X(0x1231) X(0x0210) X(0x3273) X(0x2252) X(0x52B5) X(0x4294) X(0x72F7) X(0x62D6) \
    X(0x9339) X(0x8318) X(0xB37B) X(0xA35A) X(0xD3BD) X(0xC39C) X(0xF3FF) X(0xE3DE) \
    X(0x2462) X(0x3443) X(0x0420) X(0x1401) X(0x64E6) X(0x74C7) X(0x44A4) X(0x5485) \
    X(0xA56A) X(0xB54B) X(0x8528) X(0x9509) X(0xE5EE) X(0xF5CF) X(0xC5AC) X(0xD58D) \
    X(0x3653) X(0x2672) X(0x1611) X(0x0630) X(0x76D7) X(0x66F6) X(0x5695) X(0x46B4) \
    X(0xB75B) X(0xA77A) X(0x9719) X(0x8738) X(0xF7DF) X(0xE7FE) X(0xD79D) X(0xC7BC) \
    X(0x48C4) X(0x58E5) X(0x6886) X(0x78A7) X(0x0840) X(0x1861) X(0x2802) X(0x3823) \
    X(0xC9CC) X(0xD9ED) X(0xE98E) X(0xF9AF) X(0x8948) X(0x9969) X(0xA90A) X(0xB92B) \
    X(0x5AF5) X(0x4AD4) X(0x7AB7) X(0x6A96) X(0x1A71) X(0x0A50) X(0x3A33) X(0x2A12) \
    X(0xDBFD) X(0xCBDC) X(0xFBBF) X(0xEB9E) X(0x9B79) X(0x8B58) X(0xBB3B) X(0xAB1A) \
    X(0x6CA6) X(0x7C87) X(0x4CE4) X(0x5CC5) X(0x2C22) X(0x3C03) X(0x0C60) X(0x1C41) \
    X(0xEDAE) X(0xFD8F) X(0xCDEC) X(0xDDCD) X(0xAD2A) X(0xBD0B) X(0x8D68) X(0x9D49) \
    X(0x7E97) X(0x6EB6) X(0x5ED5) X(0x4EF4) X(0x3E13) X(0x2E32) X(0x1E51) X(0x0E70) \
    X(0xFF9F) X(0xEFBE) X(0xDFDD) X(0xCFFC) X(0xBF1B) X(0xAF3A) X(0x9F59) X(0x8F78) \
    X(0x9188) X(0x81A9) X(0xB1CA) X(0xA1EB) X(0xD10C) X(0xC12D) X(0xF14E) X(0xE16F) \
    X(0x1080) X(0x00A1) X(0x30C2) X(0x20E3) X(0x5004) X(0x4025) X(0x7046) X(0x6067) \
    X(0x83B9) X(0x9398) X(0xA3FB) X(0xB3DA) X(0xC33D) X(0xD31C) X(0xE37F) X(0xF35E) \
    X(0x02B1) X(0x1290) X(0x22F3) X(0x32D2) X(0x4235) X(0x5214) X(0x6277) X(0x7256) \
    X(0xB5EA) X(0xA5CB) X(0x95A8) X(0x8589) X(0xF56E) X(0xE54F) X(0xD52C) X(0xC50D) \
    X(0x34E2) X(0x24C3) X(0x14A0) X(0x0481) X(0x7466) X(0x6447) X(0x5424) X(0x4405) \
    X(0xA7DB) X(0xB7FA) X(0x8799) X(0x97B8) X(0xE75F) X(0xF77E) X(0xC71D) X(0xD73C) \
    X(0x26D3) X(0x36F2) X(0x0691) X(0x16B0) X(0x6657) X(0x7676) X(0x4615) X(0x5634) \
    X(0xD94C) X(0xC96D) X(0xF90E) X(0xE92F) X(0x99C8) X(0x89E9) X(0xB98A) X(0xA9AB) \
    X(0x5844) X(0x4865) X(0x7806) X(0x6827) X(0x18C0) X(0x08E1) X(0x3882) X(0x28A3) \
    X(0xCB7D) X(0xDB5C) X(0xEB3F) X(0xFB1E) X(0x8BF9) X(0x9BD8) X(0xABBB) X(0xBB9A) \
    X(0x4A75) X(0x5A54) X(0x6A37) X(0x7A16) X(0x0AF1) X(0x1AD0) X(0x2AB3) X(0x3A92) \
    X(0xFD2E) X(0xED0F) X(0xDD6C) X(0xCD4D) X(0xBDAA) X(0xAD8B) X(0x9DE8) X(0x8DC9) \
    X(0x7C26) X(0x6C07) X(0x5C64) X(0x4C45) X(0x3CA2) X(0x2C83) X(0x1CE0) X(0x0CC1) \
    X(0xEF1F) X(0xFF3E) X(0xCF5D) X(0xDF7C) X(0xAF9B) X(0xBFBA) X(0x8FD9) X(0x9FF8) \
    X(0x6E17) X(0x7E36) X(0x4E55) X(0x5E74) X(0x2E93) X(0x3EB2) X(0x0ED1) X(0x1EF0) \

#ifdef __AVR__
/* The table split into high and low bytes, each 256-aligned in flash so that the
 * index is the low byte of Z and the table the high byte: 15 cycles a byte in the
 * loop below, against ~23 for the C lookup of a word table and ~100 for the bit
 * loop. lpm reaches the first 64 KiB, where .progmem sits (right after the vectors). */
#define CRC_HI(v) (uint8_t)((v) >> 8),
#define CRC_LO(v) (uint8_t)((v)&0xFF),
static const uint8_t crc_hi[256] PROGMEM __attribute__((aligned(256))) = {CRC_TABLE(CRC_HI)};
static const uint8_t crc_lo[256] PROGMEM __attribute__((aligned(256))) = {CRC_TABLE(CRC_LO)};

uint16_t proto_crc16(const uint8_t *data, uint8_t len)
{
    uint8_t hi = 0xFF, lo = 0xFF;
    if (len == 0) return 0xFFFFu;
    /* crc' = (crc << 8) ^ T[(crc >> 8) ^ b]: new high = old low ^ T_hi[i], new
     * low = T_lo[i]. */
    __asm__ volatile("1: ld   r30, %a[p]+\n"
                     "   eor  r30, %[hi]\n"
                     "   ldi  r31, hi8(%[th])\n"
                     "   lpm  %[hi], Z\n"
                     "   eor  %[hi], %[lo]\n"
                     "   ldi  r31, hi8(%[tl])\n"
                     "   lpm  %[lo], Z\n"
                     "   dec  %[n]\n"
                     "   brne 1b\n"
                     : [hi] "+&r"(hi), [lo] "+&r"(lo), [p] "+x"(data), [n] "+&r"(len)
                     : [th] "i"(crc_hi), [tl] "i"(crc_lo)
                     : "r30", "r31", "memory");
    return (uint16_t)(((uint16_t)hi << 8) | lo);
}
#else
#define CRC_WORD(v) v,
static const uint16_t crc_tab[256] = {CRC_TABLE(CRC_WORD)};

uint16_t proto_crc16(const uint8_t *data, uint8_t len)
{
    uint16_t crc = 0xFFFFu;
    for (const uint8_t *end = data + len; data != end; data++)
        crc = (uint16_t)((uint16_t)(crc << 8) ^ crc_tab[(uint8_t)((crc >> 8) ^ *data)]);
    return crc;
}
#endif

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
        put_u16(p + 16, a->out_cycles);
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

/* COBS in place over pl[0..n-1] (the payload at out+1): each zero becomes the
 * distance to the next one, the first stored at out[0]; then the delimiter. */
static inline __attribute__((always_inline)) uint8_t cobs_in_place(uint8_t *out, uint8_t n)
{
    uint8_t *code_at = out, code = 1;
    for (uint8_t *q = out + 1, *end = out + 1 + n; q != end; q++) {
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
    return cobs_in_place(out, n);
}

#if defined(__BYTE_ORDER__) && __BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__
/* The struct is the wire layout on both targets (little-endian, no padding before
 * out_cycles): the fields are one copy. */
_Static_assert(offsetof(proto_actuator_t, seq) == 0 && offsetof(proto_actuator_t, duty_lean) == 2 &&
                   offsetof(proto_actuator_t, duty_drive) == 4 &&
                   offsetof(proto_actuator_t, status) == 6 && offsetof(proto_actuator_t, cycles) == 8 &&
                   offsetof(proto_actuator_t, tau) == 12 &&
                   offsetof(proto_actuator_t, out_cycles) == 16,
               "proto_actuator_t is not the ACTUATOR wire layout");
#define ACTUATOR_FIELDS(p, a) memcpy((p), (a), LEN_ACTUATOR)
#else
#define ACTUATOR_FIELDS(p, a)                                                                  \
    do {                                                                                       \
        proto_msg_t m_;                                                                        \
        m_.type = MSG_ACTUATOR;                                                                \
        m_.u.actuator = *(a);                                                                  \
        encode_fields(&m_, (p));                                                               \
    } while (0)
#endif

uint8_t proto_encode_actuator(const proto_actuator_t *a, uint8_t *out)
{
    uint8_t *pl = out + 1;
    pl[0] = PROTO_VERSION;
    pl[1] = MSG_ACTUATOR;
    ACTUATOR_FIELDS(pl + HDR, a);
    put_u16(pl + HDR + LEN_ACTUATOR, proto_crc16(pl, HDR + LEN_ACTUATOR));
    return cobs_in_place(out, HDR + LEN_ACTUATOR + CRC_LEN);
}

/* One CRC-16 step (the table loop of proto_crc16), for the fused encoder below. */
static inline uint16_t crc_step(uint16_t crc, uint8_t b)
{
    uint8_t i = (uint8_t)((crc >> 8) ^ b);
#ifdef __AVR__
    return (uint16_t)(((uint16_t)(uint8_t)((uint8_t)crc ^ pgm_read_byte(&crc_hi[i])) << 8) |
                      pgm_read_byte(&crc_lo[i]));
#else
    return (uint16_t)((uint16_t)(crc << 8) ^ crc_tab[i]);
#endif
}

/* One payload byte through COBS into the ring: a zero closes the block whose code
 * byte sits at *at (the code is the block's length + 1), a non-zero byte is stored. */
#define COBS_PUT(ring, b, at, w, code)                                                         \
    do {                                                                                       \
        if ((b) == 0) {                                                                        \
            (ring)[at] = (code);                                                               \
            (at) = (w)++;                                                                      \
            (code) = 1;                                                                        \
        } else {                                                                               \
            (ring)[(w)++] = (b);                                                               \
            (code)++;                                                                          \
        }                                                                                      \
    } while (0)

/* CRC-16/CCITT-FALSE of the two header bytes (PROTO_VERSION, MSG_ACTUATOR) from 0xFFFF:
 * where every ACTUATOR's CRC starts after them (pinned by the vectors and by
 * tests/firmware/test_protocol_actuator.c). */
#define CRC_ACTUATOR_HDR 0x1E5Du
_Static_assert(PROTO_VERSION == 1u && MSG_ACTUATOR == 3, "CRC_ACTUATOR_HDR is the CRC of {0x01, 0x03}");

uint8_t proto_encode_actuator_ring(const proto_actuator_t *a, uint8_t *ring, uint8_t head)
{
    uint8_t at = head, w = (uint8_t)(head + 1u), code = 1;
    /* the header: two non-zero bytes, CRC precomputed */
    ring[w++] = PROTO_VERSION;
    ring[w++] = MSG_ACTUATOR;
    code = 3;
    uint8_t hi = (uint8_t)(CRC_ACTUATOR_HDR >> 8), lo = (uint8_t)CRC_ACTUATOR_HDR;
#if defined(__BYTE_ORDER__) && __BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__
    const uint8_t *src = (const uint8_t *)a; /* the wire layout (asserted above) */
#else
    uint8_t fields[LEN_ACTUATOR];
    ACTUATOR_FIELDS(fields, a);
    const uint8_t *src = fields;
#endif
#ifdef __AVR__
    if (((uint16_t)ring & 0xFFu) == 0u) {
        /* 256-aligned ring: Y walks it by its low byte only (inc YL wraps with the
         * index), Z is the table index of lpm. Per field byte: CRC 11 cycles, COBS
         * 5 (non-zero) or 8 (zero), loop 3. */
        uint8_t *wp = ring + w;
        uint8_t n = LEN_ACTUATOR, b;
        __asm__ volatile("1: ld   %[b], %a[s]+\n"
                         "   mov  r30, %[b]\n"
                         "   eor  r30, %[hi]\n"
                         "   ldi  r31, hi8(%[th])\n"
                         "   lpm  %[hi], Z\n"
                         "   eor  %[hi], %[lo]\n"
                         "   ldi  r31, hi8(%[tl])\n"
                         "   lpm  %[lo], Z\n"
                         "   tst  %[b]\n"
                         "   breq 2f\n"
                         "   st   %a[w], %[b]\n"
                         "   inc  %A[w]\n"
                         "   inc  %[code]\n"
                         "   dec  %[n]\n"
                         "   brne 1b\n"
                         "   rjmp 3f\n"
                         "2: mov  r30, %[at]\n" /* zero: the block's code byte into ring[at] */
                         "   mov  r31, %B[w]\n"
                         "   st   Z, %[code]\n"
                         "   mov  %[at], %A[w]\n"
                         "   inc  %A[w]\n"
                         "   ldi  %[code], 1\n"
                         "   dec  %[n]\n"
                         "   brne 1b\n"
                         "3:\n"
                         : [b] "=&r"(b), [s] "+x"(src), [w] "+b"(wp), [hi] "+r"(hi), [lo] "+r"(lo),
                           [code] "+d"(code), [at] "+r"(at), [n] "+r"(n)
                         : [th] "i"(crc_hi), [tl] "i"(crc_lo)
                         : "r30", "r31", "memory");
        w = (uint8_t)(uint16_t)wp;
    } else
#endif
    {
        for (uint8_t i = 0; i < LEN_ACTUATOR; i++) {
            uint8_t b = src[i];
            uint16_t crc = crc_step((uint16_t)(((uint16_t)hi << 8) | lo), b);
            hi = (uint8_t)(crc >> 8);
            lo = (uint8_t)crc;
            COBS_PUT(ring, b, at, w, code);
        }
    }
    /* the CRC, little-endian, then the last code byte and the delimiter */
    COBS_PUT(ring, lo, at, w, code);
    COBS_PUT(ring, hi, at, w, code);
    ring[at] = code;
    ring[w++] = 0x00;
    return w;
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
    /* COBS decode in place: the write pointer never passes the read pointer. Byte
     * counts in uint8_t and pointers, not indices: this loop runs for every byte
     * received, and avr-gcc widens index arithmetic to 16 bits. */
    const uint8_t *r = frame;
    uint8_t *w = frame;
    uint8_t rem = len;
    while (rem != 0) {
        uint8_t code = *r++;
        rem--;
        uint8_t k = (uint8_t)(code - 1u);
        if (code == 0 || k > rem) return PROTO_ERR_COBS;
        rem = (uint8_t)(rem - k);
        for (; k != 0; k--) *w++ = *r++;
        if (code != 0xFF && rem != 0) *w++ = 0;
    }
    uint8_t n = (uint8_t)(w - frame);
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
        a->out_cycles = get_u16(p + 16);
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

/* Copies up to k (>= 1) bytes, stopping before a 0x00; returns how many. Out of
 * line so that its few pointers stay in registers: inlined into proto_decoder_take,
 * avr-gcc spilled the read pointer to the stack (28 cycles a byte instead of ~9). */
__attribute__((noinline)) static uint8_t copy_run(uint8_t *dst, const uint8_t *src, uint8_t k)
{
    uint8_t n = 0;
    do {
        uint8_t b = *src++;
        if (b == 0x00) break;
        *dst++ = b;
        n++;
    } while (--k != 0);
    return n;
}

uint16_t proto_decoder_take(proto_decoder_t *d, const uint8_t *bytes, uint16_t n, proto_msg_t *msg,
                            int *result)
{
    /* proto_decoder_feed byte for byte, with the runs between delimiters copied in a
     * loop counted down in uint8_t (the room left in the buffer): ~10 cycles a byte
     * on the AVR, where the per-byte call was most of a frame's receive cost. */
    const uint8_t *p = bytes, *end = bytes + n;
    while (p != end) {
        if (*p == 0x00) {
            p++;
            *result = proto_decoder_feed(d, 0x00, msg);
            if (*result != -1) return (uint16_t)(p - bytes);
            continue;
        }
        if (d->overflow) { /* dropping until the next delimiter */
            while (p != end && *p != 0x00) p++;
            continue;
        }
        uint8_t room = (uint8_t)(PROTO_MAX_FRAME - 1u - d->len);
        if (room == 0) { /* the delimiter is not stored */
            p++;
            d->overflow = 1;
            count(d, PROTO_ERR_TOO_LONG);
            *result = PROTO_ERR_TOO_LONG;
            return (uint16_t)(p - bytes);
        }
        uint16_t left = (uint16_t)(end - p);
        uint8_t k = left < room ? (uint8_t)left : room;
        uint8_t c = copy_run(d->buf + d->len, p, k);
        p += c;
        d->len = (uint8_t)(d->len + c);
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
