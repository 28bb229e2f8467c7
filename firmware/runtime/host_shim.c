/* Host-only entry points for running the runtime in-process from Python (ctypes):
 * the caller owns the memory (no heap here, several rigs per process), frames to the
 * host collect in a buffer instead of a callback per frame, and one call runs a whole
 * control period. Compiled to nothing on the AVR. */
#ifdef HOST_BUILD

#include <stddef.h>
#include <string.h>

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

#endif
