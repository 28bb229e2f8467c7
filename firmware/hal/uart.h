/* UART0 at 1 Mbaud, interrupt-driven ring buffers in both directions. */
#ifndef HAL_UART_H
#define HAL_UART_H

#include <stdint.h>

/* Sizes are powers of two so the ring indices wrap with a mask. RX holds ~1.2 ms of
 * traffic at 1 Mbaud (the main loop drains it every pass, well under a period);
 * TX holds a HELLO plus an ACTUATOR, ACK and FAULT. */
#define UART_RX_SIZE 128u
#define UART_TX_SIZE 256u

void uart_init(void);
/* Pop up to `max` received bytes into `out`; returns how many. */
uint8_t uart_read(uint8_t *out, uint8_t max);
/* 1 if received bytes wait in the ring. */
uint8_t uart_rx_pending(void);
/* Queue a whole frame, or nothing if it does not fit: returns 1 if queued. */
uint8_t uart_write(const uint8_t *data, uint8_t len);
/* Bytes lost since the previous call (hardware overrun, framing error, ring full). */
uint8_t uart_take_rx_losses(void);

#endif
