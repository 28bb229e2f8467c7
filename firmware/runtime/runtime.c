/* Control-period state machine: CONFIG dispatch, safety supervisor, raw→SI,
 * control step, ACTUATOR/FAULT/ACK/HELLO emission (see runtime.h). */
#include "runtime/runtime.h"

#include <math.h>
#include <string.h>

#include "runtime/convert.h"

#ifndef BUILD_ID
#define BUILD_ID "unknown"
#endif

static void emit_msg(rt_t *rt)
{
    uint8_t n = proto_encode(&rt->msg, rt->tx);
    if (n == 0 || !rt->io.emit(rt->io.ctx, rt->tx, n)) rt->sticky |= PROTO_ST_TX_DROP;
}

static void emit_hello(rt_t *rt)
{
    memset(&rt->msg, 0, sizeof rt->msg);
    rt->msg.type = MSG_HELLO;
    proto_hello_t *h = &rt->msg.u.hello;
    h->reset_cause = rt->reset_cause;
    h->sensor_source = rt->source;
    h->active_controller = rt->ctl.id;
    strncpy(h->build_id, BUILD_ID, PROTO_BUILD_ID_MAX);
    for (uint8_t id = 0; id < CTL_COUNT && h->n_controllers < PROTO_CTL_MAX; id++) {
        if (!(rt->available & (1u << id))) continue;
        proto_ctl_entry_t *e = &h->controllers[h->n_controllers++];
        e->id = id;
        strncpy(e->name, ctl_name((ctl_id_t)id), PROTO_NAME_MAX);
    }
    emit_msg(rt);
}

static void emit_fault(rt_t *rt, uint8_t code, int32_t detail)
{
    rt->msg.type = MSG_FAULT;
    rt->msg.u.fault.code = code;
    rt->msg.u.fault.detail = detail;
    emit_msg(rt);
}

static void latch(rt_t *rt, uint8_t code, int32_t detail)
{
    if (rt->fault) return; /* the first cause is the one reported */
    rt->fault = code;
    rt->fault_detail = detail;
    rt->new_fault = 1;
}

static void set_lean_limit(rt_t *rt, float limit)
{
    rt->lean_limit = limit;
    /* The supervisor compares counts: |raw·π/32768| <= limit  <=>  |raw| <= limit/LSB
     * (floor; the limit is at most π/2 = 16 384 counts). */
    rt->lean_limit_counts = (int16_t)(limit * (1.0f / RT_INCL_RAD_PER_LSB));
}

void rt_init(rt_t *rt, uint8_t reset_cause, const rt_io_t *io)
{
    memset(rt, 0, sizeof *rt);
    rt->io = *io;
    rt->reset_cause = reset_cause;
    rt->source = PROTO_SOURCE_HIL;
    set_lean_limit(rt, RT_LEAN_LIMIT_DEFAULT);
    proto_decoder_init(&rt->dec);
    /* The laws that ctl_init accepts are the ones HELLO lists and CONFIG can select;
     * the control room marks the others by leaving c->id at CTL_COUNT. */
    for (uint8_t id = 0; id < CTL_COUNT && id < 8; id++) {
        ctl_init(&rt->ctl, (ctl_id_t)id);
        if (rt->ctl.id == id) rt->available |= (uint8_t)(1u << id);
    }
    ctl_init(&rt->ctl, CTL_PID);
    actuation_init(&rt->act);
    est_init(&rt->est);
    emit_hello(rt);
    if (reset_cause & PROTO_RESET_WATCHDOG) emit_fault(rt, FAULT_WATCHDOG_RESET, reset_cause);
}

static int finite_abs_le(float v, float max) { return isfinite(v) && fabsf(v) <= max; }

static uint8_t config(rt_t *rt, const proto_config_t *c)
{
    switch (c->op) {
    case CFG_SELECT_CONTROLLER:
        if (rt->armed) return CFG_ERR_ARMED;
        if (c->index >= CTL_COUNT || c->index >= 8 || !(rt->available & (1u << c->index)))
            return CFG_ERR_BAD_INDEX;
        ctl_init(&rt->ctl, (ctl_id_t)c->index);
        /* The measurement-stage settings are part of a controller's setup: the host
         * sends SELECT then the parameters, so they start from the defaults too. */
        est_init(&rt->est);
        return CFG_OK;
    case CFG_SET_PARAM: {
        int r = c->index >= RT_PARAM_FIRST && c->index <= RT_PARAM_LAST
                    ? est_set_param(&rt->est, c->index, c->value)
                    : ctl_set_param(&rt->ctl, c->index, c->value);
        return r == 0 ? CFG_OK : (r == -1 ? CFG_ERR_BAD_INDEX : CFG_ERR_BAD_VALUE);
    }
    case CFG_SET_LEAN_LIMIT:
        if (!(c->value > 0.0f && c->value <= RT_LEAN_LIMIT_MAX)) return CFG_ERR_BAD_VALUE;
        set_lean_limit(rt, c->value);
        return CFG_OK;
    case CFG_SET_LEAN_REF:
        if (!finite_abs_le(c->value, RT_LEAN_REF_MAX)) return CFG_ERR_BAD_VALUE;
        rt->theta_ref = c->value;
        return CFG_OK;
    case CFG_SET_POS_REF:
        if (!finite_abs_le(c->value, RT_POS_REF_MAX)) return CFG_ERR_BAD_VALUE;
        rt->x_ref = c->value;
        return CFG_OK;
    case CFG_ARM:
        /* (Re-)arming clears a latched fault and starts the laws from their initial
         * state; the sensor timeout counts from here. */
        ctl_reset(&rt->ctl);
        actuation_reset(&rt->act);
        /* A previous run may have ended fallen: the estimate restarts from the
         * inclinometer rather than carry a stale angle and bias into this one. */
        est_reset(&rt->est);
        rt->fault = 0;
        rt->new_fault = 0;
        rt->stale = 0;
        rt->armed = 1;
        return CFG_OK;
    case CFG_DISARM:
        rt->armed = 0;
        rt->fault = 0;
        rt->new_fault = 0;
        return CFG_OK;
    case CFG_REQUEST_HELLO: return CFG_OK;
    case CFG_SELECT_SOURCE:
        if (rt->armed) return CFG_ERR_ARMED;
        if (c->index > PROTO_SOURCE_REAL) return CFG_ERR_BAD_INDEX;
        if (c->index != PROTO_SOURCE_HIL &&
            (!rt->io.select_source || rt->io.select_source(rt->io.ctx, c->index) != 0))
            return CFG_ERR_UNAVAILABLE;
        if (c->index == PROTO_SOURCE_HIL && rt->io.select_source)
            rt->io.select_source(rt->io.ctx, c->index);
        rt->source = c->index;
        rt->have_sample = 0;
        rt->fresh = 0;
        return CFG_OK;
    default: return CFG_ERR_UNKNOWN_OP;
    }
}

static void dispatch(rt_t *rt)
{
    switch (rt->msg.type) {
    case MSG_SENSOR: {
        if (rt->source != PROTO_SOURCE_HIL) return; /* the real sensors own the sample */
        const proto_sensor_t *s = &rt->msg.u.sensor;
        rt->seq = s->seq;
        rt->raw.incl = s->incl_raw;
        rt->raw.gyro = s->gyro_raw;
        rt->raw.enc = s->enc_raw;
        rt->raw.fly_enc = s->flywheel_enc_raw;
        if ((s->flags & PROTO_SENSOR_X_REF_VALID) && finite_abs_le(s->x_ref, RT_POS_REF_MAX))
            rt->x_ref = s->x_ref;
        rt->fresh = 1;
        rt->have_sample = 1;
        return;
    }
    case MSG_CONFIG: {
        proto_config_t c = rt->msg.u.config;
        uint8_t err = config(rt, &c);
        rt->msg.type = MSG_ACK;
        rt->msg.u.ack.token = c.token;
        rt->msg.u.ack.op = c.op;
        rt->msg.u.ack.err = err;
        emit_msg(rt);
        if (err) emit_fault(rt, FAULT_BAD_CONFIG, (int32_t)(((uint16_t)c.op << 8) | err));
        else if (c.op == CFG_REQUEST_HELLO) emit_hello(rt);
        return;
    }
    default:
        /* Frames only the firmware sends (HELLO, ACTUATOR, ACK, FAULT): a host bug
         * or a loop-back; flagged, not acted on. */
        rt->sticky |= PROTO_ST_RX_ERROR;
        return;
    }
}

void rt_rx(rt_t *rt, const uint8_t *bytes, uint16_t n)
{
    while (n != 0) {
        int r;
        uint16_t k = proto_decoder_take(&rt->dec, bytes, n, &rt->msg, &r);
        bytes += k;
        n = (uint16_t)(n - k);
        if (r == PROTO_OK) dispatch(rt);
        else if (r > 0) rt->sticky |= PROTO_ST_RX_ERROR;
    }
}

void rt_note_rx_loss(rt_t *rt) { rt->sticky |= PROTO_ST_RX_ERROR; }

rt_out_t rt_step(rt_t *rt, const rt_raw_t *real, uint8_t real_err)
{
    uint16_t st = 0;
    uint8_t fresh;
    if (rt->source == PROTO_SOURCE_REAL) {
        fresh = real && real_err == 0;
        if (fresh) {
            rt->raw = *real;
            rt->seq++;
            rt->have_sample = 1;
        } else if (rt->armed) {
            latch(rt, FAULT_SENSOR_HW, real_err);
        }
        st |= PROTO_ST_REAL;
    } else {
        fresh = rt->fresh;
        rt->fresh = 0;
    }
    if (fresh) rt->stale = 0;
    else if (rt->stale < 0xFF) rt->stale++;
    if (!fresh) st |= PROTO_ST_STALE;
    if (!rt->have_sample) st |= PROTO_ST_NO_SENSOR;

    /* The supervisor judges the raw inclinometer, not the fused estimate it guards:
     * a stuck or failing gyro must not be able to hide a fall. In counts: no float. */
    int16_t incl = rt->raw.incl;
    uint8_t beyond = rt->have_sample &&
                     (incl > rt->lean_limit_counts || incl < -rt->lean_limit_counts);
    if (beyond) st |= PROTO_ST_LEAN_LIMIT;

    if (rt->armed) {
        if (rt->stale >= RT_SENSOR_TIMEOUT_PERIODS)
            latch(rt, FAULT_SENSOR_TIMEOUT, rt->stale);
        else if (beyond)
            latch(rt, FAULT_LEAN_LIMIT, (int32_t)(rt_incl_rad(incl) * 1e6f));
    }

    rt_out_t out = {0, 0};
    rt->tau = 0.0f;
    if (rt->armed && !rt->fault && rt->have_sample) {
        /* Only while driving, and only once a sample exists: the filters then start
         * from a real reading (arming before the first SENSOR frame must not prime
         * the lean estimate from zeros), and a run does not depend on how long the
         * host waited before it. */
        est_out_t e =
            est_step_raw(&rt->est, incl, rt->raw.gyro, rt->raw.fly_enc, rt->theta_ref);
        RT_PROF_MARK(RT_PROF_LAW);
        float tau = ctl_step(&rt->ctl, &e.meas);
        RT_PROF_MARK(RT_PROF_LAW_END);
        rt->tau = tau;
        act_result_t a = actuation_step(&rt->act, &rt->ctl, tau, e.wheel_speed_q16,
                                        rt->raw.enc, rt->x_ref);
        out.duty_lean = a.duty_lean;
        out.duty_drive = a.duty_drive;
        if (a.sat_lean) st |= PROTO_ST_SAT_LEAN;
        if (a.sat_drive) st |= PROTO_ST_SAT_DRIVE;
    }
    if (rt->armed) st |= PROTO_ST_ARMED;
    if (rt->fault) st |= PROTO_ST_FAULT;
    rt->status = st;
    rt->out = out;
    return out;
}

void rt_adapt(rt_t *rt)
{
    /* Only what this period's ctl_step left pending (nothing when the law did not
     * run, or for a non-adaptive law). */
    ctl_adapt(&rt->ctl);
}

void rt_report(rt_t *rt, uint32_t cycles, uint32_t missed, int16_t duty_lean, int16_t duty_drive)
{
    uint16_t st = (uint16_t)(rt->status | rt->sticky);
    uint8_t overrun = cycles > RT_PERIOD_CYCLES || missed > 0;
    if (overrun) st |= PROTO_ST_OVERRUN;
    rt->sticky = 0;
    proto_actuator_t a = {rt->seq, duty_lean, duty_drive, st, cycles, rt->tau, rt->out_cycles};
    rt->out_cycles = 0;
    /* the one frame of every period: its own encoder (proto_encode's bytes), into the
     * HAL's transmit ring when it takes it that way */
    uint8_t queued;
    if (rt->io.emit_actuator) {
        queued = rt->io.emit_actuator(rt->io.ctx, &a);
    } else {
        uint8_t n = proto_encode_actuator(&a, rt->tx);
        queued = rt->io.emit(rt->io.ctx, rt->tx, n);
    }
    if (!queued) rt->sticky |= PROTO_ST_TX_DROP;
    if (rt->new_fault) {
        rt->new_fault = 0;
        emit_fault(rt, rt->fault, rt->fault_detail);
    }
    if (overrun) {
        uint32_t d = missed ? missed * RT_PERIOD_CYCLES : cycles;
        emit_fault(rt, FAULT_OVERRUN, (int32_t)(d > 0x7FFFFFFFu ? 0x7FFFFFFFu : d));
    }
}
