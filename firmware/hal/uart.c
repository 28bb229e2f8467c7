/* UART0: RX ISR into a ring, TX from a ring via the UDRE ISR. The ISRs only move
 * bytes: at 1 Mbaud a byte arrives every 160 cycles and the hardware holds two. */
#include "hal/uart.h"

#include <avr/interrupt.h>
#include <avr/io.h>

/* Both rings are 256 bytes: a uint8_t index wraps by itself, no mask in the ISRs. */
#if UART_RX_SIZE != 256u || UART_TX_SIZE != 256u
#error "the ring indices wrap as uint8_t"
#endif

static volatile uint8_t rx_buf[UART_RX_SIZE];
volatile uint8_t uart_rx_head, uart_rx_tail; /* head: ISR only, tail: main only */
volatile uint8_t uart_rx_delims;             /* 0x00 bytes stored, wrapping: ISR only */
static volatile uint8_t rx_losses;
static volatile uint8_t tx_buf[UART_TX_SIZE];
static volatile uint8_t tx_head, tx_tail; /* head: main only, tail: ISR only */
#ifdef RT_PROFILE
static volatile uint8_t prof_rx, prof_tx;
#define PROF_COUNT(c) ((c)++)
uint16_t uart_prof_take(void)
{
    uint8_t sreg = SREG;
    cli();
    uint16_t r = (uint16_t)(prof_rx | ((uint16_t)prof_tx << 8));
    prof_rx = prof_tx = 0;
    SREG = sreg;
    return r;
}
#else
#define PROF_COUNT(c) ((void)0)
#endif

void uart_init(void)
{
    /* U2X with UBRR = 1: 16 MHz / (8 · 2) = 1 000 000 baud exactly. */
    UCSR0A = _BV(U2X0);
    UBRR0 = 1;
    UCSR0C = _BV(UCSZ01) | _BV(UCSZ00); /* 8N1 */
    UCSR0B = _BV(RXEN0) | _BV(TXEN0) | _BV(RXCIE0);
}

ISR(USART0_RX_vect)
{
    PROF_COUNT(prof_rx);
    uint8_t st = UCSR0A; /* read the error flags before UDR0 clears them */
    uint8_t b = UDR0;
    if (st & (_BV(DOR0) | _BV(FE0))) rx_losses++;
    uint8_t h = uart_rx_head;
    uint8_t next = (uint8_t)(h + 1u);
    if (next == uart_rx_tail) {
        rx_losses++;
        return;
    }
    rx_buf[h] = b;
    uart_rx_head = next;
    /* The main loop wakes on every byte but only decodes once a delimiter is in:
     * a frame costs one pass through the decoder, not one per byte. */
    if (b == 0) uart_rx_delims++;
}

ISR(USART0_UDRE_vect)
{
    PROF_COUNT(prof_tx);
    uint8_t t = tx_tail;
    if (t == tx_head) {
        UCSR0B &= (uint8_t)~_BV(UDRIE0);
        return;
    }
    UDR0 = tx_buf[t];
    tx_tail = (uint8_t)(t + 1u);
}

uint8_t uart_read(uint8_t *out, uint8_t max)
{
    uint8_t t = uart_rx_tail, h = uart_rx_head;
    uint8_t n = (uint8_t)(h - t);
    if (n > max) n = max;
    const volatile uint8_t *src = rx_buf;
    for (uint8_t i = 0; i < n; i++) out[i] = src[(uint8_t)(t + i)];
    uart_rx_tail = (uint8_t)(t + n);
    return n;
}

uint8_t uart_write(const uint8_t *data, uint8_t len)
{
    uint8_t h = tx_head;
    uint8_t used = (uint8_t)(h - tx_tail);
    if ((uint16_t)used + len > UART_TX_SIZE - 1u) return 0;
    volatile uint8_t *dst = tx_buf;
    for (const uint8_t *end = data + len; data != end; data++) dst[h++] = *data;
    tx_head = h;
    uint8_t sreg = SREG; /* UCSR0B is not bit-addressable and the ISR clears UDRIE0 */
    cli();
    UCSR0B |= _BV(UDRIE0);
    SREG = sreg;
    return 1;
}

uint8_t uart_take_rx_losses(void)
{
    uint8_t sreg = SREG;
    cli();
    uint8_t n = rx_losses;
    rx_losses = 0;
    SREG = sreg;
    return n;
}
