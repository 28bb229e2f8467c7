/* The firmware's control-period logic as a hardware-free state machine.
 *
 * The HAL (or a host test with a simulated clock) feeds received bytes with
 * rt_rx(), and once per Timer1 period calls rt_step() — which returns the duties
 * to write — then rt_report() with the measured cycles, which emits the ACTUATOR
 * frame (and any FAULT). Frames to the host leave through io.emit.
 *
 * Safety supervisor: disarmed at boot (duties 0 whatever the sensors say) until a
 * CONFIG ARM; while armed, no fresh sample for RT_SENSOR_TIMEOUT_PERIODS periods, or
 * |lean| beyond the lean limit, or a real-sensor read failure, latches a fault:
 * both duties 0 and a FAULT frame, until DISARM or a new ARM.
 */
#ifndef RUNTIME_RUNTIME_H
#define RUNTIME_RUNTIME_H

#include <stdint.h>

#include "control/controller.h"
#include "protocol/protocol.h"
#include "runtime/actuation.h"
#include "runtime/estimator.h"

#define RT_PERIOD_CYCLES 24000u        /* 1.5 ms at 16 MHz */
#define RT_SENSOR_TIMEOUT_PERIODS 3u   /* fault on the 3rd period in a row without a sample */
#define RT_LEAN_LIMIT_DEFAULT 0.2618f  /* rad (15°): beyond ~5° the robot cannot recover */
#define RT_LEAN_LIMIT_MAX 1.5708f      /* rad */
#define RT_LEAN_REF_MAX 0.1745f        /* rad (10°) */
#define RT_POS_REF_MAX 1000.0f         /* m */
#define RT_PWM_MAX 255                 /* 8-bit compare register */

typedef struct {
    int16_t incl; /* SCL3300 count */
    int16_t gyro; /* MPU-6050 count */
    int32_t enc;  /* drive encoder count */
    uint16_t fly_enc; /* flywheel motor encoder count, wraps (runtime/estimator.h) */
} rt_raw_t;

typedef struct {
    /* Queue one complete frame to the host; return 1 if queued, 0 if dropped. */
    uint8_t (*emit)(void *ctx, const uint8_t *frame, uint8_t len);
    /* Switch the sensor source (prepare the real sensors); 0 if it worked. May be
     * NULL: only HIL is then available. */
    uint8_t (*select_source)(void *ctx, uint8_t source);
    void *ctx;
    /* Optional (NULL: the ACTUATOR goes through emit like every frame): queue the
     * period's ACTUATOR from its fields, so that the HAL can encode it straight into
     * its transmit ring (proto_encode_actuator_ring) instead of into rt->tx and then
     * copy it. Same bytes on the wire; 1 if queued, 0 if dropped. */
    uint8_t (*emit_actuator)(void *ctx, const proto_actuator_t *a);
} rt_io_t;

typedef struct {
    int16_t duty_lean;  /* −255..255, to the flywheel compare register and DIR pin */
    int16_t duty_drive; /* −255..255, drive motor */
} rt_out_t;

typedef struct {
    rt_io_t io;
    proto_decoder_t dec;
    proto_msg_t msg; /* decode scratch */
    uint8_t tx[PROTO_MAX_FRAME];
    ctl_t ctl;
    act_t act;         /* τ→duty map and drive position loop */
    est_t est;         /* measurement stage: lean fusion, flywheel speed, momentum loop */
    uint8_t available; /* bitmask of the controller ids ctl_init accepts */
    uint8_t reset_cause;
    uint8_t source;    /* proto_source_t */
    uint8_t armed;
    uint8_t fault;     /* latched proto_fault_t, 0 = none */
    uint8_t new_fault; /* latched during this step: FAULT frame pending */
    int32_t fault_detail;
    uint8_t fresh;     /* a sample arrived since the previous step */
    uint8_t have_sample;
    uint8_t stale;     /* consecutive periods without a fresh sample */
    uint16_t seq;      /* seq of the latest sample */
    rt_raw_t raw;
    float lean_limit, theta_ref, x_ref;
    int16_t lean_limit_counts; /* lean_limit in inclinometer counts (floor) */
    uint16_t status;   /* of the current step */
    uint16_t sticky;   /* RX_ERROR / TX_DROP since the previous ACTUATOR */
    uint16_t rx_bad_seen;
    rt_out_t out;
    float tau;         /* the law's torque command of the current step, N·m (0 idle) */
    uint16_t out_cycles; /* this step's tick -> duties written (HAL-measured), for ACTUATOR */
} rt_t;

/* Boot: disarmed, HIL source, PID selected. Emits HELLO (and FAULT WATCHDOG_RESET
 * after a watchdog reset). */
void rt_init(rt_t *rt, uint8_t reset_cause, const rt_io_t *io);
/* Bytes received from the host, any chunking. */
void rt_rx(rt_t *rt, const uint8_t *bytes, uint16_t n);
/* The HAL lost received bytes (UART overrun, ring full): flagged as RX_ERROR. */
void rt_note_rx_loss(rt_t *rt);
/* One control period. `real` is the hardware sample when the source is REAL and
 * `real_err` its read error (0 = good); both are ignored in HIL mode. */
rt_out_t rt_step(rt_t *rt, const rt_raw_t *real, uint8_t real_err);
/* After the duties were written: `cycles` busy in the previous period (hal/main.c:
 * tick to the end of its rt_adapt), `missed` Timer1 ticks that
 * passed unhandled before it, and the duties as read back from the hardware.
 * Emits ACTUATOR, then FAULT frames raised in this step. */
void rt_report(rt_t *rt, uint32_t cycles, uint32_t missed, int16_t duty_lean, int16_t duty_drive);
/* After rt_report: the adaptation phase of the law that ran in rt_step (ctl_adapt),
 * off the command's latency path. Skipping it only delays the update to the next
 * rt_step (ctl_step applies a pending update first). */
void rt_adapt(rt_t *rt);

/* The HAL's measurement of this step's output phase (tick -> duties written), carried
 * by the next ACTUATOR: the host locates the firmware's tick from it (the `cycles`
 * field is the previous period's whole busy time, which includes the adaptation). */
static inline void rt_note_out_cycles(rt_t *rt, uint32_t c)
{
    rt->out_cycles = c > 0xFFFFu ? (uint16_t)0xFFFFu : (uint16_t)c;
}

#ifdef RT_PROFILE
/* Profile build only (-DRT_PROFILE, AVR): the HAL's stamp of a phase boundary inside
 * rt_step (hal/main.c): RT_PROF_LAW before ctl_step, RT_PROF_LAW_END after it. */
enum { RT_PROF_LAW = 0, RT_PROF_LAW_END = 1 };
void rt_prof_mark(uint8_t which);
#define RT_PROF_MARK(w) rt_prof_mark(w)
#else
#define RT_PROF_MARK(w) ((void)0)
#endif

static inline uint8_t rt_source(const rt_t *rt) { return rt->source; }

#endif
