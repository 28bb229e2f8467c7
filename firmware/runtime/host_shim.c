/* Host-only entry points for running the runtime in-process from Python (ctypes):
 * the caller owns the memory (no heap here, several rigs per process), frames to the
 * host collect in a buffer instead of a callback per frame, and one call runs a whole
 * control period. Compiled to nothing on the AVR. */
#ifdef HOST_BUILD

#include <math.h>
#include <stddef.h>
#include <string.h>

#include "protocol/protocol.h"

#include "runtime/runtime.h"

#define HOST_OUT_CAP 1024u /* a period emits at most ACTUATOR + FAULTs + ACK + HELLO */

typedef struct {
    rt_t rt;
    uint16_t out_len;
    uint16_t out_lost; /* frames that did not fit: flagged TX_DROP like a full UART ring */
    uint8_t out[HOST_OUT_CAP];
} host_rig_t;

static uint8_t host_emit(void *ctx, const uint8_t *frame, uint8_t len)
{
    host_rig_t *h = ctx;
    if ((uint32_t)h->out_len + len > HOST_OUT_CAP) {
        h->out_lost++;
        return 0;
    }
    memcpy(h->out + h->out_len, frame, len);
    h->out_len = (uint16_t)(h->out_len + len);
    return 1;
}

size_t host_rig_size(void) { return sizeof(host_rig_t); }

void host_rig_init(host_rig_t *h, uint8_t reset_cause)
{
    memset(h, 0, sizeof *h);
    const rt_io_t io = {host_emit, 0, h, 0}; /* ACTUATOR through host_emit too */
    rt_init(&h->rt, reset_cause, &io);
}

void host_rig_rx(host_rig_t *h, const uint8_t *bytes, uint16_t n) { rt_rx(&h->rt, bytes, n); }

/* One Timer1 period as hal/main.c runs it: step, "write" the duties, report them,
 * then the law's adaptation phase. There is no cycle counter on the host, so the
 * ACTUATOR carries cycles = 0. */
void host_rig_period(host_rig_t *h, int16_t *duty_lean, int16_t *duty_drive)
{
    rt_out_t o = rt_step(&h->rt, 0, 0);
    rt_report(&h->rt, 0, 0, o.duty_lean, o.duty_drive);
    rt_adapt(&h->rt);
    *duty_lean = o.duty_lean;
    *duty_drive = o.duty_drive;
}

/* Move up to `cap` queued bytes to `dst`; returns how many. */
uint16_t host_rig_take(host_rig_t *h, uint8_t *dst, uint16_t cap)
{
    uint16_t n = h->out_len < cap ? h->out_len : cap;
    memcpy(dst, h->out, n);
    memmove(h->out, h->out + n, (size_t)(h->out_len - n));
    h->out_len = (uint16_t)(h->out_len - n);
    return n;
}

uint16_t host_rig_lost(const host_rig_t *h) { return h->out_lost; }

/* ---- batched lockstep (hil/loop/lockstep_batch.py) ----------------------------------
 * n rigs laid out `stride` (= host_rig_size()) bytes apart from `base`, one control
 * period each per call. All arrays have n entries; rig j is skipped when run[j] == 0.
 *
 * In: when enc[j] != 0, the SENSOR frame {seq, clip16(incl[j]), clip16(gyro[j]),
 * clip32(enc_raw[j]), (float)x_ref[j], flags[j], (uint16)fly[j]} is encoded here and
 * fed through rt_rx before the period — the same bytes hil.loop.common.sensor_frame
 * builds (golden vectors); otherwise the caller fed its own bytes (a fault-injected,
 * dropped or corrupted frame) with host_rig_rx.
 *
 * Out: when the period emitted exactly one frame and it decodes as an ACTUATOR, its
 * fields land in the a_* arrays, the bytes are consumed and kind[j] = 1; nothing
 * emitted: kind[j] = 0; anything else (FAULT, ACK, HELLO, several frames): kind[j] = 2
 * and the bytes stay queued for host_rig_take, for the host decoder. */
typedef struct {
    const uint8_t *run, *enc, *flags;
    const int64_t *incl, *gyro, *enc_raw, *fly;
    const double *x_ref;
    uint8_t *kind;
    uint16_t *a_seq, *a_status, *a_out_cycles;
    int16_t *a_lean, *a_drive;
    uint32_t *a_cycles;
    float *a_tau;
} host_batch_io_t;

static int16_t clip16(int64_t v) { return v < INT16_MIN ? INT16_MIN : v > INT16_MAX ? INT16_MAX : (int16_t)v; }
static int32_t clip32(int64_t v) { return v < INT32_MIN ? INT32_MIN : v > INT32_MAX ? INT32_MAX : (int32_t)v; }

size_t host_batch_io_size(void) { return sizeof(host_batch_io_t); }

void host_rig_period_batch(uint8_t *base, size_t stride, uint32_t n, uint16_t seq,
                           const host_batch_io_t *io)
{
    uint8_t frame[PROTO_MAX_FRAME];
    for (uint32_t j = 0; j < n; j++) {
        if (!io->run[j])
            continue;
        host_rig_t *h = (host_rig_t *)(base + (size_t)j * stride);
        if (io->enc[j]) {
            proto_msg_t m = {.type = MSG_SENSOR};
            m.u.sensor.seq = seq;
            m.u.sensor.incl_raw = clip16(io->incl[j]);
            m.u.sensor.gyro_raw = clip16(io->gyro[j]);
            m.u.sensor.enc_raw = clip32(io->enc_raw[j]);
            m.u.sensor.x_ref = (float)io->x_ref[j];
            m.u.sensor.flags = io->flags[j];
            m.u.sensor.flywheel_enc_raw = (uint16_t)io->fly[j];
            uint8_t len = proto_encode(&m, frame);
            rt_rx(&h->rt, frame, len);
        }
        int16_t dl, dd;
        host_rig_period(h, &dl, &dd);
        io->kind[j] = 0;
        if (h->out_len == 0)
            continue;
        io->kind[j] = 2;
        uint16_t len = h->out_len;
        if (len > PROTO_MAX_FRAME || h->out[len - 1] != 0 || memchr(h->out, 0, len - 1u))
            continue; /* not exactly one frame */
        memcpy(frame, h->out, len - 1u);
        proto_msg_t m;
        if (proto_decode_frame(frame, (uint8_t)(len - 1u), &m) != PROTO_OK || m.type != MSG_ACTUATOR)
            continue;
        const proto_actuator_t *a = &m.u.actuator;
        io->a_seq[j] = a->seq;
        io->a_lean[j] = a->duty_lean;
        io->a_drive[j] = a->duty_drive;
        io->a_status[j] = a->status;
        io->a_cycles[j] = a->cycles;
        io->a_tau[j] = a->tau;
        io->a_out_cycles[j] = a->out_cycles;
        io->kind[j] = 1;
        h->out_len = 0;
    }
}

/* libm over arrays, for the batch plant of hil/loop/lockstep_batch.py: numpy's SIMD
 * tanh/exp differ from libm's in the last bit, and a batched run must match the
 * single run (whose scalar plant calls libm through Python's math module) bit for bit. */
void host_vec_sin(const double *x, double *y, uint32_t n)
{
    for (uint32_t j = 0; j < n; j++)
        y[j] = sin(x[j]);
}

void host_vec_tanh(const double *x, double *y, uint32_t n)
{
    for (uint32_t j = 0; j < n; j++)
        y[j] = tanh(x[j]);
}

void host_vec_exp(const double *x, double *y, uint32_t n)
{
    for (uint32_t j = 0; j < n; j++)
        y[j] = exp(x[j]);
}

#endif
