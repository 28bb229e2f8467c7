/* UART0 at 1 Mbaud, interrupt-driven ring buffers in both directions. */
#ifndef HAL_UART_H
#define HAL_UART_H

#include <stdint.h>

/* 256 bytes each, so the indices wrap as uint8_t. RX holds ~2.5 ms of traffic at
 * 1 Mbaud (two frames of the largest size); TX a HELLO plus an ACTUATOR, ACK, FAULT. */
#define UART_RX_SIZE 256u
#define UART_TX_SIZE 256u

/* Ring state the main loop polls after every wake-up; written by the RX ISR. */
extern volatile uint8_t uart_rx_head, uart_rx_tail, uart_rx_delims;

void uart_init(void);
/* Pop up to `max` received bytes into `out`; returns how many. */
uint8_t uart_read(uint8_t *out, uint8_t max);
/* Zero-copy receive: *data points at the oldest received bytes in the ring, the
 * return value is how many are contiguous there (0: none). They stay valid until
 * uart_consume(n), which releases the first n of them to the RX ISR. */
uint8_t uart_peek(const uint8_t **data);
void uart_consume(uint8_t n);
/* 1 if the received bytes are worth a pass through the decoder: a delimiter arrived
 * since `delims_seen` (a uart_rx_delims value), or the ring is half full (a stream
 * without delimiters must still drain: the decoder drops it as too long). Inline: it
 * runs after every wake-up, i.e. every received byte. */
static inline uint8_t uart_rx_ready(uint8_t delims_seen)
{
    return uart_rx_delims != delims_seen ||
           (uint8_t)(uart_rx_head - uart_rx_tail) >= UART_RX_SIZE / 2u;
}
/* Queue a whole frame, or nothing if it does not fit: returns 1 if queued. */
uint8_t uart_write(const uint8_t *data, uint8_t len);
/* Zero-copy transmit: the ring (256-aligned, so an index is the low address byte)
 * and its head, where the next frame may be written directly when uart_tx_free()
 * says it fits; uart_tx_commit(new_head) then hands the bytes to the UDRE ISR. */
extern volatile uint8_t uart_tx_buf[UART_TX_SIZE];
extern volatile uint8_t uart_tx_head, uart_tx_tail;
static inline uint8_t uart_tx_free(void)
{
    return (uint8_t)(UART_TX_SIZE - 1u - (uint8_t)(uart_tx_head - uart_tx_tail));
}
void uart_tx_commit(uint8_t head);
/* Bytes lost since the previous call (hardware overrun, framing error, ring full). */
uint8_t uart_take_rx_losses(void);
#ifdef RT_PROFILE
/* RX ISRs (low byte) and UDRE ISRs (high byte) since the previous call. */
uint16_t uart_prof_take(void);
#endif

#endif
