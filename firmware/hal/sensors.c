/* Real sensors, written to the datasheets (MPU-6050 register map rev 4.2, SCL3300
 * datasheet rev 2): compiled and size-checked here, not run — there is no
 * hardware on the CI machine and simavr models neither part.
 *
 * Wiring (Arduino Mega names): MPU-6050 SDA D20 / SCL D21 at 400 kHz, address 0x68
 * (AD0 low); SCL3300 MISO D50, MOSI D51, SCK D52, CS D53 (PB0), SPI mode 0 at 4 MHz;
 * encoder A on D2 (INT4, PE4), B on D3 (INT5, PE5). The lean axis is the gyro's X
 * axis and the inclinometer's ANG_X (mount the boards accordingly). */
#include "hal/sensors.h"

#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/wdt.h>
#include <util/delay.h>
#include <util/twi.h>

/* ---- I²C (TWI) ----------------------------------------------------------------- */
#define MPU_ADDR 0x68u
#define TWI_SPIN 2000u /* ~1 ms of polling at 16 MHz before a bus wait gives up */

static uint8_t twi_wait(void)
{
    for (uint16_t i = 0; i < TWI_SPIN; i++)
        if (TWCR & _BV(TWINT)) return 1;
    return 0;
}

static uint8_t twi_cmd(uint8_t cr)
{
    TWCR = (uint8_t)(cr | _BV(TWINT) | _BV(TWEN));
    return twi_wait();
}

static void twi_stop(void) { TWCR = _BV(TWINT) | _BV(TWEN) | _BV(TWSTO); }

/* Start (or repeated start) and address; 1 if the part acknowledged. */
static uint8_t twi_start(uint8_t sla_rw)
{
    if (!twi_cmd(_BV(TWSTA))) return 0;
    if (TW_STATUS != TW_START && TW_STATUS != TW_REP_START) return 0;
    TWDR = sla_rw;
    if (!twi_cmd(0)) return 0;
    return TW_STATUS == TW_MT_SLA_ACK || TW_STATUS == TW_MR_SLA_ACK;
}

static uint8_t twi_write(uint8_t b)
{
    TWDR = b;
    return twi_cmd(0) && TW_STATUS == TW_MT_DATA_ACK;
}

static uint8_t mpu_write(uint8_t reg, uint8_t v)
{
    uint8_t ok = twi_start((uint8_t)(MPU_ADDR << 1) | TW_WRITE) && twi_write(reg) && twi_write(v);
    twi_stop();
    return ok;
}

/* Burst read of `n` ≥ 1 registers from `reg`. */
static uint8_t mpu_read(uint8_t reg, uint8_t *out, uint8_t n)
{
    uint8_t ok = twi_start((uint8_t)(MPU_ADDR << 1) | TW_WRITE) && twi_write(reg) &&
                 twi_start((uint8_t)(MPU_ADDR << 1) | TW_READ);
    for (uint8_t i = 0; ok && i < n; i++) {
        uint8_t last = (uint8_t)(i + 1u == n);
        ok = twi_cmd(last ? 0 : _BV(TWEA)) && TW_STATUS == (last ? TW_MR_DATA_NACK : TW_MR_DATA_ACK);
        out[i] = TWDR;
    }
    twi_stop();
    return ok;
}

static uint8_t mpu_init(void)
{
    TWSR = 0;                               /* prescaler 1 */
    TWBR = (uint8_t)((F_CPU / 400000UL - 16u) / 2u); /* 400 kHz */
    uint8_t who = 0;
    if (!mpu_read(0x75, &who, 1) || who != 0x68) return 0; /* WHO_AM_I */
    return mpu_write(0x6B, 0x01)    /* PWR_MGMT_1: wake, clock from the X gyro PLL */
           && mpu_write(0x1A, 0x01) /* CONFIG: DLPF 184 Hz, 1 kHz internal rate */
           && mpu_write(0x1B, 0x00); /* GYRO_CONFIG: ±250 °/s, 131 LSB per °/s */
}

/* ---- SPI, SCL3300 -------------------------------------------------------------- */
#define SCL_SW_RESET 0xB4002098UL
#define SCL_MODE4 0xB4000338UL /* inclination mode, 10 Hz filter, low noise */
#define SCL_ENABLE_ANGLES 0xB0001F6FUL
#define SCL_READ_STATUS 0x180000E5UL
#define SCL_READ_WHOAMI 0x40000091UL
#define SCL_READ_ANG_X 0x240000C7UL
#define SPI_SPIN 200u

/* CRC-8 of the SCL3300 frame (poly 0x1D, init 0xFF, inverted), over bits 31..8. */
static uint8_t scl_crc(uint32_t frame)
{
    uint8_t crc = 0xFF;
    for (int8_t bit = 31; bit > 7; bit--) {
        uint8_t in = (uint8_t)((frame >> bit) & 1u);
        uint8_t top = (uint8_t)((crc >> 7) ^ in);
        crc = (uint8_t)(crc << 1);
        if (top) crc ^= 0x1D;
    }
    return (uint8_t)~crc;
}

static uint8_t spi_byte(uint8_t b, uint8_t *ok)
{
    SPDR = b;
    for (uint8_t i = 0; i < SPI_SPIN; i++)
        if (SPSR & _BV(SPIF)) return SPDR;
    *ok = 0;
    return 0;
}

/* One 32-bit exchange. The SCL3300 answers each request in the next frame
 * ("off-frame" protocol), so the reply returned here belongs to the previous call. */
static uint32_t scl_xfer(uint32_t req, uint8_t *ok)
{
    uint32_t r = 0;
    PORTB &= (uint8_t)~_BV(PB0);
    for (int8_t s = 24; s >= 0; s -= 8) r = (r << 8) | spi_byte((uint8_t)(req >> s), ok);
    PORTB |= _BV(PB0);
    _delay_us(10); /* minimum time between frames */
    return r;
}

static uint8_t scl_reply_ok(uint32_t r)
{
    /* Return status (bits 25..24) 01 = normal operation; CRC in the low byte. */
    return scl_crc(r) == (uint8_t)r && ((r >> 24) & 0x03u) == 0x01u;
}

static void wait_ms(uint8_t ms)
{
    while (ms--) {
        wdt_reset();
        _delay_ms(1);
    }
}

static uint8_t scl_init(void)
{
    DDRB |= _BV(PB0) | _BV(PB1) | _BV(PB2); /* SS (CS) must be an output for master mode */
    PORTB |= _BV(PB0);
    SPCR = _BV(SPE) | _BV(MSTR);           /* mode 0, MSB first, fosc/4 = 4 MHz */
    SPSR = 0;
    uint8_t ok = 1;
    scl_xfer(SCL_SW_RESET, &ok);
    wait_ms(1);
    scl_xfer(SCL_MODE4, &ok);
    scl_xfer(SCL_ENABLE_ANGLES, &ok);
    wait_ms(100); /* settling of mode 4 */
    /* Reading STATUS clears the start-up flags; the third reply is meaningful. */
    scl_xfer(SCL_READ_STATUS, &ok);
    scl_xfer(SCL_READ_STATUS, &ok);
    scl_xfer(SCL_READ_WHOAMI, &ok);
    uint32_t who = scl_xfer(SCL_READ_ANG_X, &ok); /* primes the first angle read */
    return ok && scl_crc(who) == (uint8_t)who && (uint8_t)(who >> 8) == 0xC1u;
}

/* ---- quadrature encoder ------------------------------------------------------ */
static volatile int32_t enc_count;

void encoder_init(void)
{
    DDRE &= (uint8_t)~(_BV(PE4) | _BV(PE5));
    PORTE |= _BV(PE4) | _BV(PE5);            /* pull-ups for open-collector encoders */
    EICRB = _BV(ISC40) | _BV(ISC50);         /* any edge on INT4 and INT5: ×4 decoding */
    EIFR = _BV(INTF4) | _BV(INTF5);
    EIMSK |= _BV(INT4) | _BV(INT5);
}

/* A leads B for forward motion: on an A edge, A != B means forward; on a B edge,
 * A == B means forward. */
ISR(INT4_vect)
{
    uint8_t p = PINE;
    enc_count += (((p >> PE4) ^ (p >> PE5)) & 1u) ? 1 : -1;
}

ISR(INT5_vect)
{
    uint8_t p = PINE;
    enc_count += (((p >> PE4) ^ (p >> PE5)) & 1u) ? -1 : 1;
}

/* ---- public --------------------------------------------------------------------- */
uint8_t sensors_init(void)
{
    if (!mpu_init()) return SENSORS_ERR_GYRO;
    if (!scl_init()) return SENSORS_ERR_INCL;
    return 0;
}

uint8_t sensors_read(rt_raw_t *out)
{
    uint8_t g[2];
    if (!mpu_read(0x43, g, 2)) return SENSORS_ERR_GYRO; /* GYRO_XOUT_H, _L */
    out->gyro = (int16_t)(((uint16_t)g[0] << 8) | g[1]);
    uint8_t ok = 1;
    uint32_t r = scl_xfer(SCL_READ_ANG_X, &ok); /* reply to the previous ANG_X request */
    if (!ok || !scl_reply_ok(r)) return SENSORS_ERR_INCL;
    out->incl = (int16_t)(uint16_t)(r >> 8);
    uint8_t sreg = SREG;
    cli();
    out->enc = enc_count;
    SREG = sreg;
    return 0;
}
