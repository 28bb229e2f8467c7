/* The firmware runtime on the host build, driven with a simulated clock: frames in
 * through rt_rx, one rt_step + rt_report per simulated 1.5 ms period, frames out
 * decoded with the real codec. */
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <cmocka.h>

#include <math.h>
#include <string.h>

#include "control/fx.h"
#include "protocol/protocol.h"
#include "runtime/convert.h"
#include "runtime/runtime.h"

/* ---- capture of the frames the runtime emits ----------------------------------- */
#define MAX_OUT 64
typedef struct {
    proto_decoder_t dec;
    proto_msg_t msgs[MAX_OUT];
    int n;
    uint8_t refuse; /* emulate a full TX buffer */
} sink_t;

static uint8_t sink_emit(void *ctx, const uint8_t *frame, uint8_t len)
{
    sink_t *s = ctx;
    if (s->refuse) return 0;
    assert_int_equal(frame[len - 1], 0);
    for (uint8_t i = 0; i < len; i++) {
        proto_msg_t m;
        int r = proto_decoder_feed(&s->dec, frame[i], &m);
        if (r >= 0) {
            assert_int_equal(r, PROTO_OK);
            assert_true(s->n < MAX_OUT);
            s->msgs[s->n++] = m;
        }
    }
    return 1;
}

/* The ACTUATOR as the AVR HAL queues it: encoded straight into a 256-byte transmit
 * ring (proto_encode_actuator_ring) whose head keeps running, so frames cross the
 * wrap; the ring's bytes then go through the same decoding sink. */
static uint8_t sink_ring[256];
static uint8_t sink_ring_head;
static uint8_t sink_emit_actuator(void *ctx, const proto_actuator_t *a)
{
    sink_t *s = ctx;
    if (s->refuse) return 0;
    uint8_t h = sink_ring_head, frame[PROTO_ACTUATOR_FRAME];
    sink_ring_head = proto_encode_actuator_ring(a, sink_ring, h);
    assert_int_equal((uint8_t)(sink_ring_head - h), PROTO_ACTUATOR_FRAME);
    for (uint8_t i = 0; i < PROTO_ACTUATOR_FRAME; i++) frame[i] = sink_ring[(uint8_t)(h + i)];
    return sink_emit(ctx, frame, PROTO_ACTUATOR_FRAME);
}

static uint8_t real_ok = 1;
static uint8_t sink_source(void *ctx, uint8_t source)
{
    (void)ctx;
    return source == PROTO_SOURCE_REAL && !real_ok ? 1 : 0;
}

typedef struct {
    rt_t rt;
    sink_t sink;
    uint16_t seq;
    uint32_t sim_cycles; /* simulated clock */
} rig_t;

static rig_t *rig_new(uint8_t reset_cause)
{
    static rig_t r;
    memset(&r, 0, sizeof r);
    proto_decoder_init(&r.sink.dec);
    rt_io_t io = {sink_emit, sink_source, &r.sink, sink_emit_actuator};
    rt_init(&r.rt, reset_cause, &io);
    return &r;
}

static void send(rig_t *r, const proto_msg_t *m)
{
    uint8_t buf[PROTO_MAX_FRAME];
    uint8_t n = proto_encode(m, buf);
    assert_true(n > 0);
    rt_rx(&r->rt, buf, n);
}

static void send_sensor(rig_t *r, int16_t incl, int16_t gyro, int32_t enc)
{
    proto_msg_t m = {.type = MSG_SENSOR};
    m.u.sensor.seq = ++r->seq;
    m.u.sensor.incl_raw = incl;
    m.u.sensor.gyro_raw = gyro;
    m.u.sensor.enc_raw = enc;
    send(r, &m);
}

/* Sends CONFIG and returns the ACK's error code. */
static uint8_t config(rig_t *r, uint8_t op, uint8_t index, float value)
{
    static uint8_t token;
    proto_msg_t m = {.type = MSG_CONFIG};
    m.u.config.token = ++token;
    m.u.config.op = op;
    m.u.config.index = index;
    m.u.config.value = value;
    int before = r->sink.n;
    send(r, &m);
    assert_true(r->sink.n > before);
    const proto_msg_t *a = &r->sink.msgs[before];
    assert_int_equal(a->type, MSG_ACK);
    assert_int_equal(a->u.ack.token, token);
    assert_int_equal(a->u.ack.op, op);
    return a->u.ack.err;
}

/* One simulated period: step, then report with a cycle count taken from the
 * simulated clock. Returns the ACTUATOR frame. */
static proto_actuator_t period(rig_t *r, uint32_t step_cycles)
{
    r->sink.n = 0;
    rt_out_t o = rt_step(&r->rt, NULL, 0);
    r->sim_cycles += RT_PERIOD_CYCLES;
    rt_report(&r->rt, step_cycles, 0, o.duty_lean, o.duty_drive);
    assert_true(r->sink.n >= 1);
    assert_int_equal(r->sink.msgs[0].type, MSG_ACTUATOR);
    assert_int_equal(r->sink.msgs[0].u.actuator.duty_lean, o.duty_lean);
    return r->sink.msgs[0].u.actuator;
}

static const proto_msg_t *find(const rig_t *r, uint8_t type)
{
    for (int i = 0; i < r->sink.n; i++)
        if (r->sink.msgs[i].type == type) return &r->sink.msgs[i];
    return NULL;
}

/* 2° of lean: 2 · 16384 / 90 counts. */
#define INCL_2DEG 364

/* ---- tests ------------------------------------------------------------------------ */
static void test_boot_hello(void **state)
{
    (void)state;
    rig_t *r = rig_new(PROTO_RESET_POWER_ON);
    assert_int_equal(r->sink.n, 1);
    const proto_hello_t *h = &r->sink.msgs[0].u.hello;
    assert_int_equal(r->sink.msgs[0].type, MSG_HELLO);
    assert_int_equal(h->reset_cause, PROTO_RESET_POWER_ON);
    assert_int_equal(h->sensor_source, PROTO_SOURCE_HIL);
    assert_int_equal(h->active_controller, CTL_PID);
    assert_string_equal(h->build_id, BUILD_ID);
    assert_true(h->n_controllers >= 1);
    assert_int_equal(h->controllers[0].id, CTL_PID);
    assert_string_equal(h->controllers[0].name, "pid");
}

static void test_watchdog_reset_reported(void **state)
{
    (void)state;
    rig_t *r = rig_new(PROTO_RESET_WATCHDOG);
    assert_int_equal(r->sink.n, 2);
    assert_int_equal(r->sink.msgs[1].type, MSG_FAULT);
    assert_int_equal(r->sink.msgs[1].u.fault.code, FAULT_WATCHDOG_RESET);
    assert_int_equal(r->sink.msgs[1].u.fault.detail, PROTO_RESET_WATCHDOG);
}

static void test_hello_on_request(void **state)
{
    (void)state;
    rig_t *r = rig_new(PROTO_RESET_EXTERNAL);
    r->sink.n = 0;
    assert_int_equal(config(r, CFG_REQUEST_HELLO, 0, 0.0f), CFG_OK);
    const proto_msg_t *h = find(r, MSG_HELLO);
    assert_non_null(h);
    assert_int_equal(h->u.hello.reset_cause, PROTO_RESET_EXTERNAL);
}

static void test_disarmed_at_boot_duty_zero(void **state)
{
    (void)state;
    rig_t *r = rig_new(PROTO_RESET_POWER_ON);
    for (int i = 0; i < 20; i++) {
        send_sensor(r, (int16_t)(i * 300 - 3000), (int16_t)(i * 500 - 5000), i * 1000);
        proto_actuator_t a = period(r, 1000);
        assert_int_equal(a.duty_lean, 0);
        assert_int_equal(a.duty_drive, 0);
        assert_false(a.status & PROTO_ST_ARMED);
        assert_false(a.status & PROTO_ST_FAULT);
    }
}

static void test_arm_drives_with_correct_sign_and_echoes_seq(void **state)
{
    (void)state;
    rig_t *r = rig_new(PROTO_RESET_POWER_ON);
    assert_int_equal(config(r, CFG_ARM, 0, 0.0f), CFG_OK);
    send_sensor(r, INCL_2DEG, 0, 0);
    proto_actuator_t a = period(r, 1234);
    assert_true(a.status & PROTO_ST_ARMED);
    assert_int_equal(a.seq, r->seq);
    assert_int_equal(a.cycles, 1234);
    assert_true(a.duty_lean > 0); /* positive lean is brought back with positive duty */
    assert_true(a.tau > 0.0f);    /* the law's torque command rides along, same sign */
    /* The fused lean follows a jump of the inclinometer only at the crossover, so the
     * opposite lean is checked from a fresh start: ARM re-primes the estimate. */
    assert_int_equal(config(r, CFG_ARM, 0, 0.0f), CFG_OK);
    send_sensor(r, -INCL_2DEG, 0, 0);
    a = period(r, 1234);
    assert_int_equal(a.seq, r->seq);
    assert_true(a.duty_lean < 0);
    assert_false(a.status & PROTO_ST_STALE);
}

/* Arming before the first SENSOR frame: the periods without a sample drive nothing,
 * and the lean estimate primes from the first real reading, not from zeros (which
 * would leave the fused lean crawling towards the truth at the crossover rate). */
static void test_arm_before_first_sample_primes_from_the_sample(void **state)
{
    (void)state;
    rig_t *r = rig_new(PROTO_RESET_POWER_ON);
    assert_int_equal(config(r, CFG_ARM, 0, 0.0f), CFG_OK);
    proto_actuator_t a = period(r, 100);
    assert_int_equal(a.duty_lean, 0);
    assert_true(a.tau == 0.0f);
    assert_true(a.status & PROTO_ST_NO_SENSOR);
    send_sensor(r, INCL_2DEG, 0, 0);
    a = period(r, 100);
    /* A first-period duty as large as with a fresh ARM on the same sample. */
    int16_t armed_late = a.duty_lean;
    r = rig_new(PROTO_RESET_POWER_ON);
    send_sensor(r, INCL_2DEG, 0, 0);
    assert_int_equal(config(r, CFG_ARM, 0, 0.0f), CFG_OK);
    a = period(r, 100);
    assert_true(armed_late > 0);
    assert_int_equal(armed_late, a.duty_lean);
}

/* ACTUATOR.out_cycles carries the HAL's measure of THIS step's output phase (the host
 * locates the firmware tick with it), saturated to 16 bits, and only once. */
static void test_out_cycles_ride_in_the_next_actuator_once(void **state)
{
    (void)state;
    rig_t *r = rig_new(PROTO_RESET_POWER_ON);
    rt_out_t o = rt_step(&r->rt, NULL, 0);
    rt_note_out_cycles(&r->rt, 4321u);
    r->sink.n = 0;
    rt_report(&r->rt, 9000u, 0, o.duty_lean, o.duty_drive);
    assert_int_equal(r->sink.msgs[0].type, MSG_ACTUATOR);
    assert_int_equal(r->sink.msgs[0].u.actuator.out_cycles, 4321);
    assert_int_equal(r->sink.msgs[0].u.actuator.cycles, 9000);
    proto_actuator_t a = period(r, 100); /* no new measurement: 0, not a stale 4321 */
    assert_int_equal(a.out_cycles, 0);
    o = rt_step(&r->rt, NULL, 0);
    rt_note_out_cycles(&r->rt, 70000u);
    r->sink.n = 0;
    rt_report(&r->rt, 0, 0, o.duty_lean, o.duty_drive);
    assert_int_equal(r->sink.msgs[0].u.actuator.out_cycles, 65535);
}

static void test_sequence_echo_uses_latest_sample(void **state)
{
    (void)state;
    rig_t *r = rig_new(PROTO_RESET_POWER_ON);
    send_sensor(r, 0, 0, 0);
    send_sensor(r, 0, 0, 0);
    send_sensor(r, 0, 0, 0);
    proto_actuator_t a = period(r, 0);
    assert_int_equal(a.seq, 3);
    a = period(r, 0); /* no new sample: same seq, flagged stale */
    assert_int_equal(a.seq, 3);
    assert_true(a.status & PROTO_ST_STALE);
}

static void test_sensor_timeout_faults_within_3_periods_and_latches(void **state)
{
    (void)state;
    rig_t *r = rig_new(PROTO_RESET_POWER_ON);
    assert_int_equal(config(r, CFG_ARM, 0, 0.0f), CFG_OK);
    send_sensor(r, INCL_2DEG, 0, 0);
    assert_true(period(r, 0).duty_lean != 0);
    /* The host stops: periods 1 and 2 reuse the sample, the 3rd cuts the motors. */
    proto_actuator_t a = period(r, 0);
    assert_true(a.duty_lean != 0 && (a.status & PROTO_ST_STALE));
    a = period(r, 0);
    assert_true(a.duty_lean != 0);
    a = period(r, 0);
    assert_int_equal(a.duty_lean, 0);
    assert_int_equal(a.duty_drive, 0);
    assert_true(a.status & PROTO_ST_FAULT);
    const proto_msg_t *f = find(r, MSG_FAULT);
    assert_non_null(f);
    assert_int_equal(f->u.fault.code, FAULT_SENSOR_TIMEOUT);
    assert_int_equal(f->u.fault.detail, RT_SENSOR_TIMEOUT_PERIODS);
    /* Latched: fresh samples do not bring the motors back, and FAULT is sent once. */
    for (int i = 0; i < 5; i++) {
        send_sensor(r, INCL_2DEG, 0, 0);
        a = period(r, 0);
        assert_int_equal(a.duty_lean, 0);
        assert_true(a.status & PROTO_ST_FAULT);
        assert_null(find(r, MSG_FAULT));
    }
    /* Disarm clears; re-arm drives again. */
    assert_int_equal(config(r, CFG_DISARM, 0, 0.0f), CFG_OK);
    send_sensor(r, INCL_2DEG, 0, 0);
    a = period(r, 0);
    assert_false(a.status & (PROTO_ST_FAULT | PROTO_ST_ARMED));
    assert_int_equal(config(r, CFG_ARM, 0, 0.0f), CFG_OK);
    send_sensor(r, INCL_2DEG, 0, 0);
    a = period(r, 0);
    assert_true(a.duty_lean > 0);
    assert_false(a.status & PROTO_ST_FAULT);
}

static void test_arm_without_any_sensor_times_out(void **state)
{
    (void)state;
    rig_t *r = rig_new(PROTO_RESET_POWER_ON);
    assert_int_equal(config(r, CFG_ARM, 0, 0.0f), CFG_OK);
    proto_actuator_t a = period(r, 0);
    assert_true(a.status & PROTO_ST_NO_SENSOR);
    assert_int_equal(a.duty_lean, 0);
    period(r, 0);
    a = period(r, 0);
    assert_true(a.status & PROTO_ST_FAULT);
}

static void test_lean_limit_cuts_motors(void **state)
{
    (void)state;
    rig_t *r = rig_new(PROTO_RESET_POWER_ON);
    assert_int_equal(config(r, CFG_SET_LEAN_LIMIT, 0, 0.05f), CFG_OK); /* ≈ 2.86° */
    assert_int_equal(config(r, CFG_ARM, 0, 0.0f), CFG_OK);
    send_sensor(r, INCL_2DEG, 0, 0);
    assert_true(period(r, 0).duty_lean > 0);
    send_sensor(r, 3 * 16384 / 90, 0, 0); /* 3° > limit */
    proto_actuator_t a = period(r, 0);
    assert_int_equal(a.duty_lean, 0);
    assert_int_equal(a.duty_drive, 0);
    assert_true(a.status & PROTO_ST_LEAN_LIMIT);
    assert_true(a.status & PROTO_ST_FAULT);
    const proto_msg_t *f = find(r, MSG_FAULT);
    assert_non_null(f);
    assert_int_equal(f->u.fault.code, FAULT_LEAN_LIMIT);
    float theta = rt_incl_rad(3 * 16384 / 90);
    assert_true(f->u.fault.detail > (int32_t)(theta * 1e6f) - 2 && f->u.fault.detail < (int32_t)(theta * 1e6f) + 2);
    /* Latched even when the lean comes back inside the limit. */
    send_sensor(r, 0, 0, 0);
    a = period(r, 0);
    assert_int_equal(a.duty_lean, 0);
    assert_false(a.status & PROTO_ST_LEAN_LIMIT);
    assert_true(a.status & PROTO_ST_FAULT);
}

static void test_bad_lean_limit_values_nak(void **state)
{
    (void)state;
    rig_t *r = rig_new(PROTO_RESET_POWER_ON);
    assert_int_equal(config(r, CFG_SET_LEAN_LIMIT, 0, 0.0f), CFG_ERR_BAD_VALUE);
    assert_int_equal(config(r, CFG_SET_LEAN_LIMIT, 0, -0.1f), CFG_ERR_BAD_VALUE);
    assert_int_equal(config(r, CFG_SET_LEAN_LIMIT, 0, 2.0f), CFG_ERR_BAD_VALUE);
    assert_int_equal(config(r, CFG_SET_LEAN_REF, 0, 0.5f), CFG_ERR_BAD_VALUE);
    assert_int_equal(config(r, CFG_SET_POS_REF, 0, 1e9f), CFG_ERR_BAD_VALUE);
    assert_int_equal(config(r, 99, 0, 0.0f), CFG_ERR_UNKNOWN_OP);
    const proto_msg_t *f = find(r, MSG_FAULT);
    assert_non_null(f);
    assert_int_equal(f->u.fault.code, FAULT_BAD_CONFIG);
}

static void test_controller_selection(void **state)
{
    (void)state;
    rig_t *r = rig_new(PROTO_RESET_POWER_ON);
    const proto_hello_t *h = &r->sink.msgs[0].u.hello;
    uint8_t last = h->controllers[h->n_controllers - 1].id;
    assert_int_equal(config(r, CFG_SELECT_CONTROLLER, last, 0.0f), CFG_OK);
    r->sink.n = 0;
    assert_int_equal(config(r, CFG_REQUEST_HELLO, 0, 0.0f), CFG_OK);
    assert_int_equal(find(r, MSG_HELLO)->u.hello.active_controller, last);
    assert_int_equal(config(r, CFG_SELECT_CONTROLLER, CTL_COUNT, 0.0f), CFG_ERR_BAD_INDEX);
    assert_int_equal(config(r, CFG_SELECT_CONTROLLER, CTL_PID, 0.0f), CFG_OK);
    assert_int_equal(config(r, CFG_ARM, 0, 0.0f), CFG_OK);
    assert_int_equal(config(r, CFG_SELECT_CONTROLLER, last, 0.0f), CFG_ERR_ARMED);
    assert_int_equal(config(r, CFG_SELECT_SOURCE, PROTO_SOURCE_REAL, 0.0f), CFG_ERR_ARMED);
}

static void test_param_set_and_nak_on_bad_index(void **state)
{
    (void)state;
    rig_t *r = rig_new(PROTO_RESET_POWER_ON);
    assert_int_equal(config(r, CFG_SELECT_CONTROLLER, CTL_PID, 0.0f), CFG_OK);
    assert_int_equal(config(r, CFG_SET_PARAM, 199, 1.0f), CFG_ERR_BAD_INDEX);
    assert_int_equal(config(r, CFG_SET_PARAM, CTL_PARAM_TAU_MAX, -1.0f), CFG_ERR_BAD_VALUE);
    /* A halved output clamp halves the saturated duty. */
    assert_int_equal(config(r, CFG_ARM, 0, 0.0f), CFG_OK);
    send_sensor(r, 16384 / 9, 0, 0); /* 10°: saturates */
    assert_int_equal(config(r, CFG_SET_LEAN_LIMIT, 0, 0.5f), CFG_OK);
    proto_actuator_t a = period(r, 0);
    /* Saturated at the law's clamp, mapped by control/'s τ→duty map. */
    ctl_duty_map_t map;
    ctl_duty_map_default(&map);
    map.tau_max = CTL_TAU_MAX_DEFAULT;
    int16_t full = actuation_quantise(ctl_torque_to_duty(&map, CTL_TAU_MAX_DEFAULT, 0.0f));
    assert_true(full > 0);
    assert_int_equal(a.duty_lean, full);
    assert_true(a.status & PROTO_ST_SAT_LEAN);
    /* PID indices 0..2 are kp, ki, kd (docs/controllers.md): all zero, no torque. */
    for (uint8_t i = 0; i < 3; i++) assert_int_equal(config(r, CFG_SET_PARAM, i, 0.0f), CFG_OK);
    send_sensor(r, 16384 / 9, 0, 0);
    a = period(r, 0);
    assert_int_equal(a.duty_lean, 0);
    assert_false(a.status & PROTO_ST_SAT_LEAN);
}

static void test_source_selection(void **state)
{
    (void)state;
    rig_t *r = rig_new(PROTO_RESET_POWER_ON);
    real_ok = 0;
    assert_int_equal(config(r, CFG_SELECT_SOURCE, PROTO_SOURCE_REAL, 0.0f), CFG_ERR_UNAVAILABLE);
    real_ok = 1;
    assert_int_equal(config(r, CFG_SELECT_SOURCE, 2, 0.0f), CFG_ERR_BAD_INDEX);
    assert_int_equal(config(r, CFG_SELECT_SOURCE, PROTO_SOURCE_REAL, 0.0f), CFG_OK);
    /* Real source: SENSOR frames are ignored, the HAL sample is used. */
    assert_int_equal(config(r, CFG_ARM, 0, 0.0f), CFG_OK);
    send_sensor(r, -INCL_2DEG, 0, 0);
    rt_raw_t raw = {INCL_2DEG, 0, 0, 0};
    r->sink.n = 0;
    rt_out_t o = rt_step(&r->rt, &raw, 0);
    assert_true(o.duty_lean > 0);
    rt_report(&r->rt, 0, 0, o.duty_lean, o.duty_drive);
    assert_true(r->sink.msgs[0].u.actuator.status & PROTO_ST_REAL);
    /* A failed hardware read latches SENSOR_HW. */
    r->sink.n = 0;
    o = rt_step(&r->rt, &raw, 2);
    rt_report(&r->rt, 0, 0, o.duty_lean, o.duty_drive);
    assert_int_equal(o.duty_lean, 0);
    assert_int_equal(find(r, MSG_FAULT)->u.fault.code, FAULT_SENSOR_HW);
}

static void test_overrun_flag_and_fault(void **state)
{
    (void)state;
    rig_t *r = rig_new(PROTO_RESET_POWER_ON);
    send_sensor(r, 0, 0, 0);
    proto_actuator_t a = period(r, RT_PERIOD_CYCLES);
    assert_false(a.status & PROTO_ST_OVERRUN);
    assert_null(find(r, MSG_FAULT));
    send_sensor(r, 0, 0, 0);
    a = period(r, RT_PERIOD_CYCLES + 1);
    assert_true(a.status & PROTO_ST_OVERRUN);
    const proto_msg_t *f = find(r, MSG_FAULT);
    assert_non_null(f);
    assert_int_equal(f->u.fault.code, FAULT_OVERRUN);
    assert_int_equal(f->u.fault.detail, RT_PERIOD_CYCLES + 1);
    /* Not latched: the next step is clean. */
    send_sensor(r, 0, 0, 0);
    a = period(r, 100);
    assert_false(a.status & (PROTO_ST_OVERRUN | PROTO_ST_FAULT));
}

static void test_bad_frames_flag_rx_error_once(void **state)
{
    (void)state;
    rig_t *r = rig_new(PROTO_RESET_POWER_ON);
    const uint8_t junk[] = {0x05, 0x01, 0x02, 0x00};
    rt_rx(&r->rt, junk, sizeof junk);
    send_sensor(r, 0, 0, 0);
    proto_actuator_t a = period(r, 0);
    assert_true(a.status & PROTO_ST_RX_ERROR);
    assert_int_equal(a.seq, r->seq); /* the good frame after the junk was used */
    send_sensor(r, 0, 0, 0);
    a = period(r, 0);
    assert_false(a.status & PROTO_ST_RX_ERROR);
}

static void test_tx_drop_flagged(void **state)
{
    (void)state;
    rig_t *r = rig_new(PROTO_RESET_POWER_ON);
    r->sink.refuse = 1;
    rt_out_t o = rt_step(&r->rt, NULL, 0);
    rt_report(&r->rt, 0, 0, o.duty_lean, o.duty_drive); /* this ACTUATOR is dropped */
    r->sink.refuse = 0;
    proto_actuator_t a = period(r, 0);
    assert_true(a.status & PROTO_ST_TX_DROP);
}

static void test_conversions(void **state)
{
    (void)state;
    /* Exact scales of the parts: 16384 counts = 90°, 131 LSB per °/s, 2048 counts per
     * wheel revolution of radius 0.2032 m. */
    assert_float_equal(rt_incl_rad(16384), RT_PI / 2.0f, 1e-6);
    assert_float_equal(rt_incl_rad(-8192), -RT_PI / 4.0f, 1e-6);
    assert_float_equal(rt_gyro_rad_s(131), RT_PI / 180.0f, 1e-7);
    assert_float_equal(rt_gyro_rad_s(-32768), -32768.0f / 131.0f * RT_PI / 180.0f, 1e-4);
    assert_float_equal(rt_enc_m(2048), 2.0f * RT_PI * 0.2032f, 1e-6);
    assert_float_equal(rt_enc_m(-1024), -RT_PI * 0.2032f, 1e-6);
}

static void test_drive_loop_runs_towards_x_ref(void **state)
{
    (void)state;
    rig_t *r = rig_new(PROTO_RESET_POWER_ON);
    assert_int_equal(config(r, CFG_SET_POS_REF, 0, 1.0f), CFG_OK);
    assert_int_equal(config(r, CFG_ARM, 0, 0.0f), CFG_OK);
    send_sensor(r, 0, 0, 0);
    proto_actuator_t a = period(r, 0);
    assert_true(a.duty_drive > 0); /* target ahead: drive forward */
    send_sensor(r, 0, 0, 4096); /* 2 revolutions = 2.55 m: past the target */
    a = period(r, 0);
    assert_true(a.duty_drive < 0);
}

static void test_quantise(void **state)
{
    (void)state;
    assert_int_equal(actuation_quantise(0.0f), 0);
    assert_int_equal(actuation_quantise(1.0f), 255);
    assert_int_equal(actuation_quantise(-2.0f), -255);
    assert_int_equal(actuation_quantise(0.5f), 128); /* 127.5 rounds away from zero */
    assert_int_equal(actuation_quantise(-0.5f), -128);
    assert_int_equal(actuation_quantise(0.001f), 0);
    assert_int_equal(actuation_quantise(NAN), 0);
}

static void test_x_ref_from_sensor_frame(void **state)
{
    (void)state;
    rig_t *r = rig_new(PROTO_RESET_POWER_ON);
    proto_msg_t m = {.type = MSG_SENSOR};
    m.u.sensor.seq = 1;
    m.u.sensor.x_ref = 0.75f;
    m.u.sensor.flags = PROTO_SENSOR_X_REF_VALID;
    send(r, &m);
    assert_float_equal(r->rt.x_ref, 0.75f, 0.0);
    m.u.sensor.x_ref = 2.0f;
    m.u.sensor.flags = 0; /* not valid: the CONFIG reference stays */
    send(r, &m);
    assert_float_equal(r->rt.x_ref, 0.75f, 0.0);
}


/* ---- measurement stage (runtime/estimator.c) --------------------------------------- */
#define DT CTL_DT_S
#define DEG (RT_PI / 180.0f)

/* A true lean swinging at 2 Hz, an inclinometer lagging 0.17 s with 0.3° bias, a gyro
 * with 0.3°/s bias: the fused angle must beat the inclinometer by far, and the law's
 * rate must lose the bias. */
static void test_fusion_removes_lag_and_gyro_bias(void **state)
{
    (void)state;
    est_t e;
    est_init(&e);
    float y = 0.0f, se_incl = 0.0f, se_fused = 0.0f, se_rate = 0.0f;
    const float a_lag = 1.0f - expf(-DT / 0.17f), w = 2.0f * RT_PI * 2.0f;
    int n = 0;
    for (int k = 0; k < 20000; k++) { /* 30 s */
        float t = (float)k * DT;
        float th = 1.0f * DEG * sinf(w * t), thd = 1.0f * DEG * w * cosf(w * t);
        y += a_lag * (th - y);
        est_out_t o = est_step(&e, y + 0.3f * DEG, thd + 0.3f * DEG, 0, 0.0f);
        if (t > 20.0f) {
            float ei = y + 0.3f * DEG - th, ef = o.meas.theta - th, er = o.meas.theta_dot - thd;
            se_incl += ei * ei;
            se_fused += ef * ef;
            se_rate += er * er;
            n++;
        }
    }
    float rms_incl = sqrtf(se_incl / n), rms_fused = sqrtf(se_fused / n);
    /* Lag at 2 Hz ≈ 0.9° of error; fused: the bias and a crossover-sized residue. */
    assert_true(rms_incl > 0.7f * DEG);
    assert_true(rms_fused < 0.4f * DEG);
    assert_true(sqrtf(se_rate / n) < 0.05f * DEG); /* bias learnt */
}

static void test_fusion_off_passes_raw(void **state)
{
    (void)state;
    est_t e;
    est_init(&e);
    assert_int_equal(est_set_param(&e, RT_PARAM_FUSE_WC, 0.0f), 0);
    est_out_t o = est_step(&e, 0.01f, 0.2f, 0, 0.0f);
    o = est_step(&e, 0.03f, -0.1f, 0, 0.0f);
    assert_true(o.meas.theta == 0.03f);
    assert_true(o.meas.theta_dot == -0.1f);
}

/* Counts advancing at a constant speed through the 16-bit wrap, both directions. */
static void test_wheel_speed_through_wrap(void **state)
{
    (void)state;
    const float speeds[] = {30.0f, -55.0f, 0.7f};
    for (unsigned s = 0; s < 3; s++) {
        est_t e;
        est_init(&e);
        assert_int_equal(est_set_param(&e, RT_PARAM_MM_KP, 0.0f), 0);
        assert_int_equal(est_set_param(&e, RT_PARAM_MM_KI, 0.0f), 0);
        double phi = 60000.0 * RT_FLY_RAD_PER_COUNT; /* near the wrap */
        est_out_t o = {{0, 0, 0}, 0};
        float sum = 0.0f;
        for (int k = 0; k < 1000; k++) {
            uint16_t c = (uint16_t)(uint32_t)(int64_t)floor(phi / RT_FLY_RAD_PER_COUNT);
            o = est_step(&e, 0.0f, 0.0f, c, 0.0f);
            if (k >= 500) sum += est_wheel_speed(&o);
            phi += speeds[s] * DT;
            assert_true(o.meas.theta_ref == 0.0f); /* momentum loop off */
        }
        /* Mean over 0.75 s: within one count over the window of the true speed. */
        float tol = RT_FLY_RAD_PER_COUNT / (500 * DT) + 1e-3f * fabsf(speeds[s]);
        assert_true(fabsf(sum / 500 - speeds[s]) < tol);
        assert_true(fabsf(est_wheel_speed(&o) - speeds[s]) < 0.6f); /* one period, filtered */
    }
    est_t e;
    est_init(&e);
    assert_int_equal(est_set_param(&e, RT_PARAM_BEMF, 0.0f), 0);
    est_step(&e, 0.0f, 0.0f, 100, 0.0f);
    assert_true(est_step(&e, 0.0f, 0.0f, 200, 0.0f).wheel_speed_q16 == 0);
}

/* A wheel spinning at +40 rad/s moves the setpoint negative (gravity then asks for a
 * braking torque), growing with the integral up to the clamp; the sign flips with it. */
static void test_momentum_loop_moves_setpoint(void **state)
{
    (void)state;
    for (int sign = -1; sign <= 1; sign += 2) {
        est_t e;
        est_init(&e);
        uint16_t c = 0;
        float prev = 0.0f, ref = 0.0f;
        int count_per_period = sign * 76; /* 76 counts / 1.5 ms ≈ 39.8 rad/s */
        for (int k = 0; k < 40000; k++) {
            ref = est_step(&e, 0.0f, 0.0f, c, 0.01f).meas.theta_ref;
            c = (uint16_t)(c + count_per_period);
            if (k > 100) assert_true(sign * (ref - 0.01f) <= sign * (prev - 0.01f) + 1e-7f);
            prev = ref;
        }
        assert_true(fabsf(ref - (0.01f - sign * RT_MM_REF_MAX_DEFAULT)) < 1e-5f); /* clamped */
    }
    est_t e;
    est_init(&e);
    uint16_t c = 0;
    for (int k = 0; k < 2000; k++, c = (uint16_t)(c + 76)) {
        float r = est_step(&e, 0.0f, 0.0f, c, 0.0f).meas.theta_ref;
        if (k == 1999) assert_true(r < -RT_MM_KP_DEFAULT * 35.0f); /* proportional part */
    }
}

static void test_runtime_params_validated_and_reset_by_select(void **state)
{
    (void)state;
    rig_t *r = rig_new(PROTO_RESET_POWER_ON);
    assert_int_equal(config(r, CFG_SET_PARAM, RT_PARAM_FUSE_WC, -1.0f), CFG_ERR_BAD_VALUE);
    assert_int_equal(config(r, CFG_SET_PARAM, RT_PARAM_FUSE_WC, NAN), CFG_ERR_BAD_VALUE);
    assert_int_equal(config(r, CFG_SET_PARAM, RT_PARAM_BEMF, 1.5f), CFG_ERR_BAD_VALUE);
    assert_int_equal(config(r, CFG_SET_PARAM, RT_PARAM_LAST + 1, 0.0f), CFG_ERR_BAD_INDEX);
    assert_true(r->rt.est.fuse_wc == RT_FUSE_WC_DEFAULT);
    assert_int_equal(config(r, CFG_SET_PARAM, RT_PARAM_MM_KP, 0.0f), CFG_OK);
    assert_int_equal(config(r, CFG_SET_PARAM, RT_PARAM_WHEEL_TF, 0.05f), CFG_OK);
    assert_true(r->rt.est.mm_kp == 0.0f);
    assert_int_equal(config(r, CFG_SELECT_CONTROLLER, CTL_RIBTC, 0.0f), CFG_OK);
    assert_true(r->rt.est.mm_kp == RT_MM_KP_DEFAULT);
    assert_true(r->rt.est.wheel_tf == RT_WHEEL_TF_DEFAULT);
}

/* Upright, wheel at ~40 rad/s: with the measured speed the duty carries the back-EMF
 * term (0.01167·40·255 ≈ 119 counts more than the stall map gives). */
static void test_duty_map_uses_measured_wheel_speed(void **state)
{
    (void)state;
    int16_t duty[2];
    for (int bemf = 0; bemf <= 1; bemf++) {
        rig_t *r = rig_new(PROTO_RESET_POWER_ON);
        assert_int_equal(config(r, CFG_SET_PARAM, RT_PARAM_MM_KP, 0.0f), CFG_OK);
        assert_int_equal(config(r, CFG_SET_PARAM, RT_PARAM_MM_KI, 0.0f), CFG_OK);
        assert_int_equal(config(r, CFG_SET_PARAM, RT_PARAM_BEMF, (float)bemf), CFG_OK);
        assert_int_equal(config(r, CFG_ARM, 0, 0.0f), CFG_OK);
        proto_actuator_t a = {0};
        for (int k = 0; k < 200; k++) {
            proto_msg_t m = {.type = MSG_SENSOR};
            m.u.sensor.seq = ++r->seq;
            m.u.sensor.flywheel_enc_raw = (uint16_t)(k * 76);
            send(r, &m);
            a = period(r, 1000);
        }
        duty[bemf] = a.duty_lean;
    }
    int diff = duty[1] - duty[0];
    assert_true(diff > 110 && diff < 128);
}

/* The per-period stage's fast primitives against the definitions they replace, bit
 * for bit: fx_kmul vs fx_coef_mul (every shift, seeded products incl. the int32 edges)
 * and fx_i32_from_float_p2_fast vs fx_i32_from_float_p2 (seeded float bit patterns over
 * every exponent, both signs, NaN, infinities, denormals, every shift used). */
static void test_fast_fixed_point_primitives_match_definitions(void **state)
{
    (void)state;
    uint32_t s = 4242u;
    static const int32_t edge[] = {0, 1, -1, 255, -256, 65535, -65536, INT32_MAX, INT32_MIN};
    for (uint32_t n = 0; n < 60000u; ++n) {
        s = s * 1664525u + 1013904223u;
        int32_t a = n < 9u * 17u ? edge[n % 9u] : (int32_t)s;
        if (n & 1u) a >>= (s >> 27);
        s = s * 1664525u + 1013904223u;
        fx_coef_t k = {(uint16_t)(s >> 16), (uint8_t)(n % 17u)};
        if (k.sh == 16u) k.sh = FX_COEF_ONE;
        assert_int_equal(fx_kmul(a, fx_kmul_from_coef(k)), fx_coef_mul(a, k));
        union {
            uint32_t u;
            float f;
        } x = {s * 2654435761u};
        uint8_t sh = (uint8_t)(n % 31u);
        assert_int_equal(fx_i32_from_float_p2_fast(x.f, sh), fx_i32_from_float_p2(x.f, sh));
        x.f = (float)(int32_t)s * 1e-9f; /* the normal range: |x| < 2.2 */
        assert_int_equal(fx_i32_from_float_p2_fast(x.f, sh), fx_i32_from_float_p2(x.f, sh));
    }
    assert_int_equal(fx_i32_from_float_p2_fast(NAN, 8), 0);
    assert_int_equal(fx_i32_from_float_p2_fast(INFINITY, 8), INT32_MAX);
    assert_int_equal(fx_i32_from_float_p2_fast(-INFINITY, 8), INT32_MIN);
    assert_int_equal(fx_i32_from_float_p2_fast(-2.5f, 0), -3); /* half away from zero */
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_boot_hello),
        cmocka_unit_test(test_fast_fixed_point_primitives_match_definitions),
        cmocka_unit_test(test_watchdog_reset_reported),
        cmocka_unit_test(test_hello_on_request),
        cmocka_unit_test(test_disarmed_at_boot_duty_zero),
        cmocka_unit_test(test_arm_drives_with_correct_sign_and_echoes_seq),
        cmocka_unit_test(test_arm_before_first_sample_primes_from_the_sample),
        cmocka_unit_test(test_out_cycles_ride_in_the_next_actuator_once),
        cmocka_unit_test(test_sequence_echo_uses_latest_sample),
        cmocka_unit_test(test_sensor_timeout_faults_within_3_periods_and_latches),
        cmocka_unit_test(test_arm_without_any_sensor_times_out),
        cmocka_unit_test(test_lean_limit_cuts_motors),
        cmocka_unit_test(test_bad_lean_limit_values_nak),
        cmocka_unit_test(test_controller_selection),
        cmocka_unit_test(test_param_set_and_nak_on_bad_index),
        cmocka_unit_test(test_source_selection),
        cmocka_unit_test(test_overrun_flag_and_fault),
        cmocka_unit_test(test_bad_frames_flag_rx_error_once),
        cmocka_unit_test(test_tx_drop_flagged),
        cmocka_unit_test(test_conversions),
        cmocka_unit_test(test_x_ref_from_sensor_frame),
        cmocka_unit_test(test_drive_loop_runs_towards_x_ref),
        cmocka_unit_test(test_quantise),
        cmocka_unit_test(test_fusion_removes_lag_and_gyro_bias),
        cmocka_unit_test(test_fusion_off_passes_raw),
        cmocka_unit_test(test_wheel_speed_through_wrap),
        cmocka_unit_test(test_momentum_loop_moves_setpoint),
        cmocka_unit_test(test_runtime_params_validated_and_reset_by_select),
        cmocka_unit_test(test_duty_map_uses_measured_wheel_speed),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
