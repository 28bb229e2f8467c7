/* UART0: RX ISR into a ring, TX from a ring via the UDRE ISR. The ISRs only move
 * bytes: at 1 Mbaud a byte arrives every 160 cycles and the hardware holds two.
 *
 * Both ISRs run once per byte of every frame in and out (~46 per period), so they
 * are written in assembly with only the registers they touch saved: ~45 cycles each
 * including entry and reti, against ~75 for avr-gcc's (which saves r0, r1, RAMPZ
 * and a scratch register it does not need). Build with -DUART_C_ISR for the C
 * versions below them, which do the same thing and are the readable definition. */
#include "hal/uart.h"

#include <avr/interrupt.h>
#include <avr/io.h>

/* Both rings are 256 bytes: a uint8_t index wraps by itself, no mask in the ISRs. */
#if UART_RX_SIZE != 256u || UART_TX_SIZE != 256u
#error "the ring indices wrap as uint8_t"
#endif

/* Not static: the assembly ISRs name them. */
volatile uint8_t uart_rx_buf[UART_RX_SIZE];
volatile uint8_t uart_rx_head, uart_rx_tail; /* head: ISR only, tail: main only */
volatile uint8_t uart_rx_delims;             /* 0x00 bytes stored, wrapping: ISR only */
volatile uint8_t uart_rx_losses;
/* 256-aligned: proto_encode_actuator_ring walks it by the pointer's low byte. */
volatile uint8_t uart_tx_buf[UART_TX_SIZE] __attribute__((aligned(256)));
volatile uint8_t uart_tx_head, uart_tx_tail; /* head: main only, tail: ISR only */
#ifdef RT_PROFILE
volatile uint8_t uart_prof_rx, uart_prof_tx;
uint16_t uart_prof_take(void)
{
    uint8_t sreg = SREG;
    cli();
    uint16_t r = (uint16_t)(uart_prof_rx | ((uint16_t)uart_prof_tx << 8));
    uart_prof_rx = uart_prof_tx = 0;
    SREG = sreg;
    return r;
}
#endif

void uart_init(void)
{
    /* U2X with UBRR = 1: 16 MHz / (8 · 2) = 1 000 000 baud exactly. */
    UCSR0A = _BV(U2X0);
    UBRR0 = 1;
    UCSR0C = _BV(UCSZ01) | _BV(UCSZ00); /* 8N1 */
    UCSR0B = _BV(RXEN0) | _BV(TXEN0) | _BV(RXCIE0);
}

#define UART_STR_(x) #x
#define UART_STR(x) UART_STR_(x)

#ifndef UART_C_ISR
#ifdef RT_PROFILE
#define PROF_ASM(counter) "  lds r24, " counter "\n  inc r24\n  sts " counter ", r24\n"
#else
#define PROF_ASM(counter) ""
#endif
/* File-scope assembly rather than ISR_NAKED: -fstack-usage rejects naked functions
 * (see hal/main.c). Data-space addresses of the USART registers: UCSR0A 0xC0,
 * UCSR0B 0xC1, UDR0 0xC6 (checked against avr/io.h below). The ring address is
 * added with subi/sbci of its negation, the AVR idiom for a 16-bit immediate add. */
_Static_assert(_SFR_MEM_ADDR(UCSR0A) == 0xC0 && _SFR_MEM_ADDR(UCSR0B) == 0xC1 &&
                   _SFR_MEM_ADDR(UDR0) == 0xC6,
               "USART0 register addresses differ from the ones the assembly ISRs use");
#if DOR0 != 3 || FE0 != 4 || UDRIE0 != 5
#error "USART0 bit positions differ from the ones the assembly ISRs use"
#endif
__asm__(".section .text." UART_STR(USART0_RX_vect) ",\"ax\",@progbits\n"
        ".global " UART_STR(USART0_RX_vect) "\n"
        UART_STR(USART0_RX_vect) ":\n"
        "  push r24\n"
        "  in   r24, 0x3f\n" /* SREG */
        "  push r24\n"
        "  push r25\n"
        "  push r30\n"
        "  push r31\n"
        PROF_ASM("uart_prof_rx")
        "  lds  r24, 0xC0\n" /* UCSR0A: the error flags are only valid before UDR0 is read */
        "  lds  r25, 0xC6\n" /* UDR0 */
        "  andi r24, 0x18\n" /* DOR0 | FE0 */
        "  breq 1f\n"
        "  lds  r24, uart_rx_losses\n"
        "  inc  r24\n"
        "  sts  uart_rx_losses, r24\n"
        "1:\n"
        "  lds  r24, uart_rx_head\n"
        "  lds  r30, uart_rx_tail\n"
        "  dec  r30\n"       /* full when head + 1 == tail */
        "  cp   r24, r30\n"
        "  breq 3f\n"
        "  mov  r30, r24\n"
        "  ldi  r31, 0\n"
        "  subi r30, lo8(-(uart_rx_buf))\n"
        "  sbci r31, hi8(-(uart_rx_buf))\n"
        "  st   Z, r25\n"
        "  inc  r24\n"
        "  sts  uart_rx_head, r24\n"
        /* The main loop only decodes once a delimiter is in: one decoder pass per
         * frame, not one per byte. */
        "  tst  r25\n"
        "  brne 2f\n"
        "  lds  r24, uart_rx_delims\n"
        "  inc  r24\n"
        "  sts  uart_rx_delims, r24\n"
        "2:\n"
        "  pop  r31\n"
        "  pop  r30\n"
        "  pop  r25\n"
        "  pop  r24\n"
        "  out  0x3f, r24\n"
        "  pop  r24\n"
        "  reti\n"
        "3:\n" /* ring full: the byte is lost and counted */
        "  lds  r24, uart_rx_losses\n"
        "  inc  r24\n"
        "  sts  uart_rx_losses, r24\n"
        "  rjmp 2b\n"
        ".previous\n");

__asm__(".section .text." UART_STR(USART0_UDRE_vect) ",\"ax\",@progbits\n"
        ".global " UART_STR(USART0_UDRE_vect) "\n"
        UART_STR(USART0_UDRE_vect) ":\n"
        "  push r24\n"
        "  in   r24, 0x3f\n"
        "  push r24\n"
        "  push r30\n"
        "  push r31\n"
        PROF_ASM("uart_prof_tx")
        "  lds  r24, uart_tx_tail\n"
        "  lds  r30, uart_tx_head\n"
        "  cp   r24, r30\n"
        "  breq 2f\n"
        "  mov  r30, r24\n"
        "  ldi  r31, 0\n"
        "  subi r30, lo8(-(uart_tx_buf))\n"
        "  sbci r31, hi8(-(uart_tx_buf))\n"
        "  ld   r30, Z\n"
        "  sts  0xC6, r30\n" /* UDR0 */
        "  inc  r24\n"
        "  sts  uart_tx_tail, r24\n"
        "1:\n"
        "  pop  r31\n"
        "  pop  r30\n"
        "  pop  r24\n"
        "  out  0x3f, r24\n"
        "  pop  r24\n"
        "  reti\n"
        "2:\n" /* ring empty: stop the interrupt until uart_write queues more */
        "  lds  r24, 0xC1\n" /* UCSR0B */
        "  andi r24, 0xDF\n" /* ~UDRIE0 */
        "  sts  0xC1, r24\n"
        "  rjmp 1b\n"
        ".previous\n");
#else
#ifdef RT_PROFILE
#define PROF_COUNT(c) ((c)++)
#else
#define PROF_COUNT(c) ((void)0)
#endif
ISR(USART0_RX_vect)
{
    PROF_COUNT(uart_prof_rx);
    uint8_t st = UCSR0A; /* read the error flags before UDR0 clears them */
    uint8_t b = UDR0;
    if (st & (_BV(DOR0) | _BV(FE0))) uart_rx_losses++;
    uint8_t h = uart_rx_head;
    uint8_t next = (uint8_t)(h + 1u);
    if (next == uart_rx_tail) {
        uart_rx_losses++;
        return;
    }
    uart_rx_buf[h] = b;
    uart_rx_head = next;
    if (b == 0) uart_rx_delims++;
}

ISR(USART0_UDRE_vect)
{
    PROF_COUNT(uart_prof_tx);
    uint8_t t = uart_tx_tail;
    if (t == uart_tx_head) {
        UCSR0B &= (uint8_t)~_BV(UDRIE0);
        return;
    }
    UDR0 = uart_tx_buf[t];
    uart_tx_tail = (uint8_t)(t + 1u);
}
#endif

uint8_t uart_peek(const uint8_t **data)
{
    uint8_t t = uart_rx_tail, h = uart_rx_head;
    /* Contiguous run only: up to the ring's end, the rest on the next call. The ISR
     * writes only past head, so these bytes are stable until uart_consume. */
    uint8_t n = h >= t ? (uint8_t)(h - t) : (uint8_t)(UART_RX_SIZE - t);
    *data = (const uint8_t *)uart_rx_buf + t;
    return n;
}

void uart_consume(uint8_t n) { uart_rx_tail = (uint8_t)(uart_rx_tail + n); }

uint8_t uart_read(uint8_t *out, uint8_t max)
{
    uint8_t t = uart_rx_tail, h = uart_rx_head;
    uint8_t n = (uint8_t)(h - t);
    if (n > max) n = max;
    const volatile uint8_t *src = uart_rx_buf;
    for (uint8_t i = 0; i < n; i++) out[i] = src[(uint8_t)(t + i)];
    uart_rx_tail = (uint8_t)(t + n);
    return n;
}

uint8_t uart_write(const uint8_t *data, uint8_t len)
{
    uint8_t h = uart_tx_head;
    uint8_t used = (uint8_t)(h - uart_tx_tail);
    if ((uint16_t)used + len > UART_TX_SIZE - 1u) return 0;
    volatile uint8_t *dst = uart_tx_buf;
    for (const uint8_t *end = data + len; data != end; data++) dst[h++] = *data;
    uart_tx_commit(h);
    return 1;
}

void uart_tx_commit(uint8_t head)
{
    uart_tx_head = head; /* volatile: after the bytes it publishes */
    uint8_t sreg = SREG; /* UCSR0B is not bit-addressable and the ISR clears UDRIE0 */
    cli();
    UCSR0B |= _BV(UDRIE0);
    SREG = sreg;
}

uint8_t uart_take_rx_losses(void)
{
    uint8_t sreg = SREG;
    cli();
    uint8_t n = uart_rx_losses;
    uart_rx_losses = 0;
    SREG = sreg;
    return n;
}
