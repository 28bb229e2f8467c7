/* UART0: RX ISR into a ring, TX from a ring via the UDRE ISR. The ISRs only move
 * bytes: at 1 Mbaud a byte arrives every 160 cycles and the hardware holds two. */
#include "hal/uart.h"

#include <avr/interrupt.h>
#include <avr/io.h>

#define RX_MASK (UART_RX_SIZE - 1u)
#define TX_MASK (UART_TX_SIZE - 1u)

static volatile uint8_t rx_buf[UART_RX_SIZE];
static volatile uint8_t rx_head, rx_tail; /* head: ISR only, tail: main only */
static volatile uint8_t rx_losses;
static volatile uint8_t tx_buf[UART_TX_SIZE];
static volatile uint8_t tx_head, tx_tail; /* head: main only, tail: ISR only */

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
    uint8_t st = UCSR0A; /* read the error flags before UDR0 clears them */
    uint8_t b = UDR0;
    if (st & (_BV(DOR0) | _BV(FE0))) rx_losses++;
    uint8_t next = (uint8_t)((rx_head + 1u) & RX_MASK);
    if (next == rx_tail) {
        rx_losses++;
        return;
    }
    rx_buf[rx_head] = b;
    rx_head = next;
}

ISR(USART0_UDRE_vect)
{
    uint8_t t = tx_tail;
    if (t == tx_head) {
        UCSR0B &= (uint8_t)~_BV(UDRIE0);
        return;
    }
    UDR0 = tx_buf[t];
    tx_tail = (uint8_t)((t + 1u) & TX_MASK);
}

uint8_t uart_read(uint8_t *out, uint8_t max)
{
    uint8_t n = 0, t = rx_tail, h = rx_head;
    while (t != h && n < max) {
        out[n++] = rx_buf[t];
        t = (uint8_t)((t + 1u) & RX_MASK);
    }
    rx_tail = t;
    return n;
}

uint8_t uart_rx_pending(void) { return rx_head != rx_tail; }

uint8_t uart_write(const uint8_t *data, uint8_t len)
{
    uint8_t h = tx_head;
    uint8_t used = (uint8_t)((h - tx_tail) & TX_MASK);
    if ((uint16_t)used + len > UART_TX_SIZE - 1u) return 0;
    for (uint8_t i = 0; i < len; i++) {
        tx_buf[h] = data[i];
        h = (uint8_t)((h + 1u) & TX_MASK);
    }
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
