/* Wire protocol between the firmware and the host (docs/protocol.md).
 *
 * Frame on the wire: COBS(payload) 0x00, where
 *   payload = [version u8][type u8][fields, little-endian][CRC-16/CCITT-FALSE u16 LE]
 * and the CRC covers version..fields. The byte layout is pinned by the golden
 * vectors in firmware/protocol/vectors.txt, which the Python codec reproduces too.
 *
 * No heap, no I/O: the same code builds for the ATmega2560 and for the host.
 */
#ifndef PROTOCOL_PROTOCOL_H
#define PROTOCOL_PROTOCOL_H

#include <stdint.h>

#define PROTO_VERSION 1u

/* Payload bound (version..CRC). Below 254 so COBS adds exactly one code byte and
 * encoding can run in place. */
#define PROTO_MAX_PAYLOAD 120u
/* Bytes on the wire for the largest frame: COBS code byte + payload + delimiter. */
#define PROTO_MAX_FRAME (PROTO_MAX_PAYLOAD + 2u)

#define PROTO_BUILD_ID_MAX 24u /* HELLO build id, chars */
#define PROTO_NAME_MAX 8u      /* HELLO controller name, chars */
#define PROTO_CTL_MAX 8u       /* HELLO controller entries */

typedef enum {
    MSG_HELLO = 0x01,    /* firmware → host */
    MSG_SENSOR = 0x02,   /* host → firmware */
    MSG_ACTUATOR = 0x03, /* firmware → host, once per control period */
    MSG_CONFIG = 0x04,   /* host → firmware */
    MSG_ACK = 0x05,      /* firmware → host, reply to CONFIG (err 0 = ACK, else NAK) */
    MSG_FAULT = 0x06,    /* firmware → host */
} proto_type_t;

/* Why a frame was dropped; same names and order as hil.protocol.BadFrame. */
typedef enum {
    PROTO_OK = 0,
    PROTO_ERR_TOO_LONG, /* more bytes than PROTO_MAX_FRAME before a delimiter */
    PROTO_ERR_COBS,     /* a COBS code byte points past the end of the frame */
    PROTO_ERR_SHORT,    /* fewer than 4 payload bytes (version, type, CRC) */
    PROTO_ERR_CRC,      /* CRC mismatch */
    PROTO_ERR_VERSION,  /* version byte != PROTO_VERSION */
    PROTO_ERR_TYPE,     /* unknown message type */
    PROTO_ERR_LENGTH,   /* field bytes do not match the type's layout */
    PROTO_ERR_COUNT
} proto_err_t;

/* MCUSR bits as reported in HELLO.reset_cause (same bit positions as the chip). */
#define PROTO_RESET_POWER_ON 0x01u
#define PROTO_RESET_EXTERNAL 0x02u
#define PROTO_RESET_BROWN_OUT 0x04u
#define PROTO_RESET_WATCHDOG 0x08u
#define PROTO_RESET_JTAG 0x10u

typedef enum { PROTO_SOURCE_HIL = 0, PROTO_SOURCE_REAL = 1 } proto_source_t;

/* SENSOR.flags */
#define PROTO_SENSOR_X_REF_VALID 0x01u /* x_ref overrides the CONFIG position reference */

/* ACTUATOR.status */
#define PROTO_ST_ARMED 0x0001u
#define PROTO_ST_FAULT 0x0002u      /* a fault is latched: motors off until disarm/re-arm */
#define PROTO_ST_STALE 0x0004u      /* no fresh SENSOR sample this period (last one reused) */
#define PROTO_ST_LEAN_LIMIT 0x0008u /* |lean| beyond the configured limit */
#define PROTO_ST_SAT_LEAN 0x0010u   /* flywheel duty clamped */
#define PROTO_ST_SAT_DRIVE 0x0020u  /* drive duty clamped */
#define PROTO_ST_OVERRUN 0x0040u    /* last step exceeded the period, or ticks were missed */
#define PROTO_ST_NO_SENSOR 0x0080u  /* no sample received since boot / source change */
#define PROTO_ST_REAL 0x0100u       /* sensor source is the real IMU */
#define PROTO_ST_RX_ERROR 0x0200u   /* a bad frame was dropped since the previous ACTUATOR */
#define PROTO_ST_TX_DROP 0x0400u    /* a frame to the host was dropped (TX buffer full) */

typedef enum {
    CFG_SELECT_CONTROLLER = 1, /* index = ctl_id_t */
    CFG_SET_PARAM = 2,         /* index, value */
    CFG_SET_LEAN_LIMIT = 3,    /* value, rad (> 0) */
    CFG_SET_LEAN_REF = 4,      /* value, rad */
    CFG_SET_POS_REF = 5,       /* value, m */
    CFG_ARM = 6,
    CFG_DISARM = 7,
    CFG_REQUEST_HELLO = 8, /* ACK, then HELLO */
    CFG_SELECT_SOURCE = 9, /* index = proto_source_t */
} proto_cfg_op_t;

typedef enum {
    CFG_OK = 0,
    CFG_ERR_UNKNOWN_OP = 1,
    CFG_ERR_BAD_INDEX = 2,
    CFG_ERR_BAD_VALUE = 3,
    CFG_ERR_ARMED = 4,       /* refused while armed */
    CFG_ERR_UNAVAILABLE = 5, /* e.g. real sensors did not answer */
} proto_cfg_err_t;

typedef enum {
    FAULT_SENSOR_TIMEOUT = 1, /* detail: periods since the last SENSOR frame; latches */
    FAULT_LEAN_LIMIT = 2,     /* detail: lean, µrad; latches */
    FAULT_WATCHDOG_RESET = 3, /* detail: MCUSR at boot; sent after the boot HELLO */
    FAULT_OVERRUN = 4,        /* detail: cycles of the step (or missed ticks × 24000) */
    FAULT_BAD_CONFIG = 5,     /* detail: op << 8 | err, for every NAK */
    FAULT_SENSOR_HW = 6,      /* detail: 1 gyro, 2 inclinometer; latches */
} proto_fault_t;

typedef struct {
    uint8_t id;
    char name[PROTO_NAME_MAX + 1];
} proto_ctl_entry_t;

typedef struct {
    uint8_t reset_cause;   /* MCUSR bits */
    uint8_t sensor_source; /* proto_source_t */
    uint8_t active_controller;
    char build_id[PROTO_BUILD_ID_MAX + 1];
    uint8_t n_controllers;
    proto_ctl_entry_t controllers[PROTO_CTL_MAX];
} proto_hello_t;

typedef struct {
    uint16_t seq;
    int16_t incl_raw; /* SCL3300 angle count: deg = raw·90/16384 */
    int16_t gyro_raw; /* MPU-6050 ±250 °/s: 131 LSB per °/s */
    int32_t enc_raw;  /* drive encoder, 2048 counts per wheel revolution */
    float x_ref;      /* drive position reference, m (if flags & X_REF_VALID) */
    uint8_t flags;
    uint16_t flywheel_enc_raw; /* flywheel motor encoder, 2000 counts per motor rev, wraps */
} proto_sensor_t;

typedef struct {
    uint16_t seq;       /* seq of the SENSOR sample the step used */
    int16_t duty_lean;  /* flywheel: signed compare value written, −255..255 */
    int16_t duty_drive; /* drive: signed compare value written, −255..255 */
    uint16_t status;    /* PROTO_ST_* */
    uint32_t cycles;    /* CPU cycles of the control step */
    float tau;          /* the law's flywheel torque command after its clamp, N·m */
    uint16_t out_cycles; /* this step: tick -> duties written, CPU cycles (saturated) */
} proto_actuator_t;

typedef struct {
    uint8_t token; /* echoed in the ACK */
    uint8_t op;    /* proto_cfg_op_t */
    uint8_t index;
    float value;
} proto_config_t;

typedef struct {
    uint8_t token;
    uint8_t op;
    uint8_t err; /* proto_cfg_err_t, 0 = accepted */
} proto_ack_t;

typedef struct {
    uint8_t code; /* proto_fault_t */
    int32_t detail;
} proto_fault_msg_t;

typedef struct {
    uint8_t type; /* proto_type_t */
    union {
        proto_hello_t hello;
        proto_sensor_t sensor;
        proto_actuator_t actuator;
        proto_config_t config;
        proto_ack_t ack;
        proto_fault_msg_t fault;
    } u;
} proto_msg_t;

/* CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final xor). */
uint16_t proto_crc16(const uint8_t *data, uint8_t len);

/* Encode `msg` into `out` (at least PROTO_MAX_FRAME bytes) as a complete frame
 * ending with the 0x00 delimiter. Returns the frame length, 0 if `msg` cannot be
 * encoded (unknown type, HELLO strings too long). */
uint8_t proto_encode(const proto_msg_t *msg, uint8_t *out);
/* proto_encode of an ACTUATOR, byte for byte, without the message dispatch (the one
 * frame of every period). */
uint8_t proto_encode_actuator(const proto_actuator_t *a, uint8_t *out);

/* Bytes on the wire of an ACTUATOR frame: code byte, 22 payload bytes, delimiter. */
#define PROTO_ACTUATOR_FRAME 24u
/* proto_encode_actuator's frame written straight into a 256-byte transmit ring from
 * index `head` on (indices wrap as uint8_t; the caller has checked that
 * PROTO_ACTUATOR_FRAME bytes are free there): one pass computes the CRC and the COBS
 * codes together, with no intermediate frame and no copy. Returns the index after the
 * delimiter, i.e. head + PROTO_ACTUATOR_FRAME. On the AVR a 256-aligned ring takes an
 * assembly loop (the ring's low address byte is the index). */
uint8_t proto_encode_actuator_ring(const proto_actuator_t *a, uint8_t *ring, uint8_t head);

/* Decode one frame (COBS bytes without the delimiter), in place: `frame` is
 * overwritten. Fills *msg and returns PROTO_OK, or the reason it was dropped. */
proto_err_t proto_decode_frame(uint8_t *frame, uint8_t len, proto_msg_t *msg);

/* Stream decoder: feed bytes as they arrive; resynchronises on every 0x00. */
typedef struct {
    uint8_t buf[PROTO_MAX_FRAME];
    uint8_t len;
    uint8_t overflow; /* dropping bytes until the next delimiter */
    uint16_t errors[PROTO_ERR_COUNT]; /* saturating counts per reason */
    uint16_t frames;                  /* good frames, wrapping */
} proto_decoder_t;

void proto_decoder_init(proto_decoder_t *d);
/* Feed one byte. Returns PROTO_OK with *msg filled when it completed a good frame,
 * the reason when it completed a bad one (also counted), and -1 otherwise. */
int proto_decoder_feed(proto_decoder_t *d, uint8_t byte, proto_msg_t *msg);
/* The same over a run of bytes: consumes them up to and including the first byte at
 * which proto_decoder_feed would have returned something other than -1, stores that
 * value in *result (-1 if none) and returns how many bytes it consumed. */
uint16_t proto_decoder_take(proto_decoder_t *d, const uint8_t *bytes, uint16_t n, proto_msg_t *msg,
                            int *result);

#endif
