// virtual_mega: an ATmega2560 at 16 MHz on libsimavr, with UART0 exposed either
// over a cycle-exact lockstep pipe protocol (stdin/stdout) or on a pseudo-terminal
// throttled to the wall clock. Protocol and flags: docs/virtual_mega.md.
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <getopt.h>
#include <poll.h>
#include <pty.h>
#include <signal.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/inotify.h>
#include <sys/mman.h>
#include <sys/prctl.h>
#include <sys/resource.h>
#include <sys/stat.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include <avr_timer.h>
#include <avr_uart.h>
#include <sim_avr.h>
#include <sim_core.h>
#include <sim_cycle_timers.h>
#include <sim_elf.h>
#include <sim_hex.h>
#include <sim_irq.h>

#include "virtual_mega.h"

#define F_CPU_HZ 16000000u
#define IO_SNAPSHOT_BASE 0x20u
#define IO_SNAPSHOT_LEN 0x1E0u // 0x20..0x1FF: every IO/extended IO register
#define RX_QUEUE_CAP (1u << 16)
#define TX_PENDING_CAP 4096u

// UART0 and watchdog registers of the ATmega2560 (data-space addresses).
#define R_UCSR0A 0xC0
#define R_UCSR0B 0xC1
#define R_UCSR0C 0xC2
#define R_UBRR0L 0xC4
#define R_UBRR0H 0xC5
#define R_WDTCSR 0x60

enum { MODE_LOCKSTEP, MODE_REALTIME };

typedef struct {
	uint64_t cycle;
	uint8_t byte;
} tx_event_t;

static struct {
	int mode;
	const char *firmware;
	const char *bootloader;
	const char *flash_image;
	int reset_on_open;
	int baud_check;
	int overrun_model;
	int stats;
	uint32_t quantum_us;
	uint32_t max_catchup_us;
	uint32_t reset_hold_ms;
	const char *heartbeat;
	uint32_t hold_after_us;
} opt = {
	.mode = MODE_LOCKSTEP,
	.reset_on_open = 1,
	.baud_check = 1,
	.overrun_model = 1,
	.quantum_us = 150,
	.max_catchup_us = 1000,
	.reset_hold_ms = 20,
	.hold_after_us = 2250,
};

static avr_t *avr;
static avr_uart_t *uart0;
static avr_irq_t *uart_in_irq;
static volatile sig_atomic_t stop_signal;

// Bytes waiting to enter UART0 RX, each with the earliest cycle it may start.
static struct {
	uint8_t byte[RX_QUEUE_CAP];
	uint64_t not_before[RX_QUEUE_CAP];
	uint32_t head, count;
	uint64_t line_free_at; // the RX line is busy with the previous frame until then
	int in_flight;         // a byte whose stop bit has not arrived yet
	uint64_t dropped;      // overruns modelled on the real chip's 2-byte FIFO
} rx;

// Bytes the firmware wrote to UDR0, held until their stop bit has left the UART.
static struct {
	tx_event_t ev[TX_PENDING_CAP];
	uint32_t head, count;
	uint64_t busy_until;
	uint64_t lost;
} tx;

static uint8_t *flash_saved; // last flash contents written to --flash-image
static uint64_t boot_reset_count;

static void die(int code, const char *fmt, ...)
{
	va_list ap;
	va_start(ap, fmt);
	fputs("virtual_mega: ", stderr);
	vfprintf(stderr, fmt, ap);
	fputc('\n', stderr);
	va_end(ap);
	exit(code);
}

static void on_signal(int sig) { stop_signal = sig; }

// ---- UART timing ------------------------------------------------------------

// simavr always counts a parity bit; the real chip sends start + data + optional
// parity + stop bits, so recompute the frame time from the registers the firmware set.
static uint32_t uart_frame_cycles(void)
{
	const uint8_t *d = avr->data;
	uint32_t ubrr = (uint32_t)(d[R_UBRR0L] | ((d[R_UBRR0H] & 0x0F) << 8));
	uint32_t per_bit = (ubrr + 1) * ((d[R_UCSR0A] & 0x02) ? 8u : 16u);
	uint32_t ucsz = ((d[R_UCSR0C] >> 1) & 3u) | ((d[R_UCSR0B] & 0x04) ? 4u : 0u);
	static const uint8_t databits[8] = {5, 6, 7, 8, 8, 8, 8, 9};
	uint32_t bits = 1 + databits[ucsz] + (((d[R_UCSR0C] >> 4) & 3u) ? 1u : 0u) +
			((d[R_UCSR0C] & 0x08) ? 2u : 1u);
	return per_bit * bits;
}

static uint32_t uart_baud(void)
{
	const uint8_t *d = avr->data;
	uint32_t ubrr = (uint32_t)(d[R_UBRR0L] | ((d[R_UBRR0H] & 0x0F) << 8));
	return F_CPU_HZ / ((ubrr + 1) * ((d[R_UCSR0A] & 0x02) ? 8u : 16u));
}

static void sync_uart_timing(void)
{
	if (uart0)
		uart0->cycles_per_byte = uart_frame_cycles();
}

static void on_uart_tx(struct avr_irq_t *irq, uint32_t value, void *param)
{
	(void)irq;
	(void)param;
	sync_uart_timing();
	uint64_t start = avr->cycle > tx.busy_until ? avr->cycle : tx.busy_until;
	tx.busy_until = start + uart_frame_cycles();
	if (tx.count == TX_PENDING_CAP) {
		tx.lost++;
		return;
	}
	tx_event_t *e = &tx.ev[(tx.head + tx.count) % TX_PENDING_CAP];
	e->cycle = tx.busy_until;
	e->byte = (uint8_t)value;
	tx.count++;
}

static avr_cycle_count_t rx_start_next(avr_t *a, avr_cycle_count_t when, void *param);

// Inject the head of the queue now if the line is free, else arm a timer for it.
static void rx_schedule(avr_t *a)
{
	if (!rx.count || rx.in_flight)
		return;
	uint64_t at = rx.not_before[rx.head] > rx.line_free_at ? rx.not_before[rx.head]
							       : rx.line_free_at;
	if (at <= a->cycle)
		rx_start_next(a, a->cycle, NULL);
	else
		avr_cycle_timer_register(a, at - a->cycle, rx_start_next, NULL);
}

// The real USART holds two received bytes plus one in its shift register; while
// those are unread, each new frame overwrites the shift register (DOR). simavr's
// FIFO is 64 deep, so enforce the limit at each stop bit. DOR0 itself is not set:
// simavr would then reject every later byte, which the real chip does not.
static avr_cycle_count_t rx_stop_bit(avr_t *a, avr_cycle_count_t when, void *param)
{
	(void)param;
	(void)when;
	rx.in_flight = 0;
	if (opt.overrun_model && uart0) {
		uart_fifo_t *f = &uart0->input;
		const unsigned m = uart_fifo_fifo_size - 1;
		unsigned unread = (unsigned)(f->write - f->read) & m;
		if (unread > 3) {
			unsigned last = (f->write - 1u) & m, prev = (f->write - 2u) & m;
			f->buffer[prev] = f->buffer[last];
			f->write = (FIFO_CURSOR_TYPE)last;
			rx.dropped++;
		}
	}
	rx_schedule(a);
	return 0;
}

// Start bit of the next queued byte: hand it to simavr's UART (which raises RXC one
// frame later) and block the line for one frame time.
static avr_cycle_count_t rx_start_next(avr_t *a, avr_cycle_count_t when, void *param)
{
	(void)param;
	if (!rx.count || rx.in_flight)
		return 0;
	uint64_t at = rx.not_before[rx.head];
	if (at < rx.line_free_at)
		at = rx.line_free_at;
	if (at > when)
		return at;
	sync_uart_timing();
	uint8_t b = rx.byte[rx.head];
	rx.head = (rx.head + 1) % RX_QUEUE_CAP;
	rx.count--;
	uint32_t frame = uart_frame_cycles();
	rx.line_free_at = when + frame;
	rx.in_flight = 1;
	avr_raise_irq(uart_in_irq, b);
	avr_cycle_timer_register(a, frame, rx_stop_bit, NULL);
	return 0;
}

static int rx_enqueue(uint8_t b, uint64_t not_before)
{
	if (rx.count == RX_QUEUE_CAP)
		return -1;
	uint32_t i = (rx.head + rx.count) % RX_QUEUE_CAP;
	rx.byte[i] = b;
	rx.not_before[i] = not_before;
	rx.count++;
	if (rx.count == 1)
		rx_schedule(avr);
	return 0;
}

static void rx_tx_reset(void)
{
	rx.head = rx.count = 0;
	rx.in_flight = 0;
	rx.line_free_at = avr->cycle;
	tx.head = tx.count = 0;
	tx.busy_until = avr->cycle;
	avr_cycle_timer_cancel(avr, rx_start_next, NULL);
	avr_cycle_timer_cancel(avr, rx_stop_bit, NULL);
}

// ---- chip setup ---------------------------------------------------------------

// simavr's default sleep handler paces to the wall clock on every SLEEP; time is
// ours to manage (lockstep: none, real time: the outer loop).
static void no_sleep(avr_t *a, avr_cycle_count_t how_long)
{
	(void)a;
	(void)how_long;
}

static void load_hex(const char *path, int is_bootloader)
{
	ihex_chunk_p chunks = NULL;
	int n = read_ihex_chunks(path, &chunks);
	if (n <= 0)
		die(2, "cannot read Intel HEX '%s'", path);
	for (int i = 0; i < n; i++) {
		if (chunks[i].baseaddr + chunks[i].size > avr->flashend + 1)
			die(2, "HEX '%s' chunk at 0x%x does not fit in flash", path,
			    chunks[i].baseaddr);
		memcpy(avr->flash + chunks[i].baseaddr, chunks[i].data, chunks[i].size);
		if (is_bootloader && i == 0) {
			avr->reset_pc = chunks[i].baseaddr; // the BOOTRST fuse
			avr->pc = avr->reset_pc;
		}
	}
	free_ihex_chunks(chunks);
}

static void load_flash_image(void)
{
	FILE *f = fopen(opt.flash_image, "rb");
	if (!f)
		return; // first run: start from the firmware/bootloader given
	size_t n = fread(avr->flash, 1, avr->flashend + 1, f);
	fclose(f);
	if (n != avr->flashend + 1)
		die(2, "--flash-image '%s' has %zu bytes, expected %u", opt.flash_image, n,
		    avr->flashend + 1);
}

static void save_flash_image(void)
{
	if (!opt.flash_image || !flash_saved)
		return;
	if (!memcmp(flash_saved, avr->flash, avr->flashend + 1))
		return;
	char tmp[4096];
	snprintf(tmp, sizeof tmp, "%s.tmp.%d", opt.flash_image, (int)getpid());
	FILE *f = fopen(tmp, "wb");
	if (!f) {
		fprintf(stderr, "virtual_mega: cannot write '%s': %s\n", tmp, strerror(errno));
		return;
	}
	size_t n = fwrite(avr->flash, 1, avr->flashend + 1, f);
	if (fclose(f) != 0 || n != avr->flashend + 1 || rename(tmp, opt.flash_image) != 0) {
		fprintf(stderr, "virtual_mega: saving flash image failed: %s\n", strerror(errno));
		unlink(tmp);
		return;
	}
	memcpy(flash_saved, avr->flash, avr->flashend + 1);
}

static int has_suffix(const char *s, const char *suf)
{
	size_t a = strlen(s), b = strlen(suf);
	return a >= b && !strcasecmp(s + a - b, suf);
}

static void quiet_logger(avr_t *a, const int level, const char *fmt, va_list ap)
{
	// The firmware under test talks through UART bytes, not simavr's log; keep
	// only errors (e.g. crash reasons) and never touch stdout (the protocol pipe).
	if (level > LOG_ERROR || (a && level > a->log))
		return;
	vfprintf(stderr, fmt, ap);
}

// ---- phase-correct PWM on the 16-bit timers (WGM 1-3) ---------------------------
//
// simavr 1.6's ATmega2560 tables leave WGM 1-3 of Timer1/3/4/5 empty ("none"): such a
// timer runs with TOP 0, raising TOVn every prescaler period, TCNTn reads 0 and no
// compare match ever happens. Its own phase-correct kind (avr_timer_wgm_fc_pwm, used by
// other cores) counts one slope only: period prescaler x (TOP + 1), one match per
// period. The harness models these modes as the datasheet describes them (ATmega2560
// 17.9.5 and the timing diagrams 17.10): TCNTn counts BOTTOM..TOP..BOTTOM, one step
// per prescaler edge (period 2 x TOP timer clocks: 510 at 8 bits, 490.2 Hz at clk/64);
// a flag is set at the timer clock that leaves the value (OCFnx when TCNTn leaves
// OCRnx, counting up and counting down; TOVn when it leaves BOTTOM); the compare
// registers are double-buffered: the CPU writes (and reads back) the buffer, which the
// compare unit takes at TOP. The prescaler is the chip's free-running one, so timer
// clock edges fall on multiples of N cycles since reset. simavr's own model is kept
// inert for these modes (a wgm_op kind it does not know) and keeps every other mode.
// Not modelled: the OCnx pin levels (the harness reads duties from OCRnx).

#define PC_INERT_KIND 0x7F // no avr_timer_wgm_* kind: simavr schedules nothing

typedef struct {
	avr_timer_t *t;
	int on;                  // counting in a phase-correct mode
	uint32_t top, pre;       // TOP, prescaler (cycles per timer clock)
	uint64_t anchor;         // a timer-clock edge; from it on, phase == anchor_phase
	uint32_t anchor_phase;   // 0 .. 2 TOP - 1: TCNT = phase <= TOP ? phase : 2 TOP - phase
	uint32_t frozen_phase;   // where a stopped counter stood (keeps its direction)
	int frozen;
	uint64_t block_edge;     // a TCNT write blocks compare matches at the next edge
	uint16_t ocr[AVR_TIMER_COMP_COUNT]; // the compare registers (data[] is the buffer)
	uint64_t events;         // flags set (TOV + OCF), for --stats
} pc_timer_t;

static pc_timer_t pc_timers[4];
static int pc_count;
static int pc_model = 1;        // --simavr-timers turns it off (comparison runs)
static uint64_t prescaler_origin; // cycle of the last chip reset: the prescaler's phase

typedef struct {
	pc_timer_t *pt;
	avr_io_addr_t addr;
	avr_io_write_t w;
	void *w_param;
	avr_io_read_t r;
	void *r_param;
} pc_hook_t;

static pc_hook_t pc_hooks[16];
static int pc_hook_count;

static uint16_t reg16(avr_io_addr_t lo, avr_io_addr_t hi)
{
	return (uint16_t)(avr->data[lo] | (hi ? avr->data[hi] << 8 : 0));
}

static uint32_t pc_tri(const pc_timer_t *pt, uint32_t phase)
{
	return phase <= pt->top ? phase : 2 * pt->top - phase;
}

// Phase at cycle c (c >= anchor): the edges at anchor + k N, k >= 1, each advance it.
static uint32_t pc_phase_at(const pc_timer_t *pt, uint64_t c)
{
	uint64_t k = (c - pt->anchor) / pt->pre;
	return (uint32_t)((pt->anchor_phase + k) % (2 * pt->top));
}

// Is leaving phase q an event (a flag to set or the TOP update)?
static int pc_is_event(const pc_timer_t *pt, uint32_t q)
{
	if (q == 0 || q == pt->top)
		return 1;
	for (int i = 0; i < AVR_TIMER_COMP_COUNT; i++) {
		if (!pt->t->comp[i].r_ocr)
			continue;
		uint32_t o = pt->ocr[i];
		if (q == o || (o > 0 && o < pt->top && q == 2 * pt->top - o))
			return 1;
	}
	return 0;
}

// The cycle of the next edge that leaves an event phase, the counter standing at
// `phase` since edge `edge`.
static uint64_t pc_next_event(const pc_timer_t *pt, uint64_t edge, uint32_t phase)
{
	uint32_t period = 2 * pt->top;
	uint32_t best = period; // TOV (q = 0) is always an event: found within one period
	uint32_t cand[2 + 2 * AVR_TIMER_COMP_COUNT];
	int n = 0;
	cand[n++] = 0;
	cand[n++] = pt->top;
	for (int i = 0; i < AVR_TIMER_COMP_COUNT; i++) {
		if (!pt->t->comp[i].r_ocr)
			continue;
		uint32_t o = pt->ocr[i];
		if (o <= pt->top)
			cand[n++] = o;
		if (o > 0 && o < pt->top)
			cand[n++] = period - o;
	}
	for (int i = 0; i < n; i++) {
		uint32_t d = (cand[i] + period - phase) % period; // edges after the next one
		if (d < best)
			best = d;
	}
	return edge + (uint64_t)(best + 1) * pt->pre;
}

static avr_cycle_count_t pc_event(avr_t *a, avr_cycle_count_t when, void *param)
{
	pc_timer_t *pt = param;
	avr_timer_t *t = pt->t;
	for (;;) {
		// `when` is an edge: it leaves the phase the counter stood at until now.
		uint32_t q = pc_phase_at(pt, when - 1);
		pt->anchor = when;
		pt->anchor_phase = (q + 1) % (2 * pt->top);
		if (pc_is_event(pt, q)) {
			if (when != pt->block_edge)
				for (int i = 0; i < AVR_TIMER_COMP_COUNT; i++) {
					if (!t->comp[i].r_ocr)
						continue;
					uint32_t o = pt->ocr[i];
					if (q == o || (o > 0 && o < pt->top && q == 2 * pt->top - o)) {
						avr_raise_interrupt(a, &t->comp[i].interrupt);
						pt->events++;
					}
				}
			if (q == 0) {
				avr_raise_interrupt(a, &t->overflow);
				pt->events++;
			}
			if (q == pt->top) // double buffer: the compare unit takes OCRnx at TOP
				for (int i = 0; i < AVR_TIMER_COMP_COUNT; i++)
					if (t->comp[i].r_ocr)
						pt->ocr[i] = reg16(t->comp[i].r_ocr, t->comp[i].r_ocrh);
		}
		uint64_t next = pc_next_event(pt, when, pt->anchor_phase);
		if (next > a->cycle)
			return next;
		when = next; // more than one event behind (prescaler 1 and a long instruction)
	}
}

static void pc_stop(pc_timer_t *pt)
{
	if (!pt->on)
		return;
	pt->frozen_phase = pc_phase_at(pt, avr->cycle);
	pt->frozen = 1;
	uint32_t v = pc_tri(pt, pt->frozen_phase);
	avr->data[pt->t->r_tcnt] = (uint8_t)v;
	if (pt->t->r_tcnth)
		avr->data[pt->t->r_tcnth] = (uint8_t)(v >> 8);
	avr_cycle_timer_cancel(avr, pc_event, pt);
	pt->on = 0;
}

// The counter stands at `phase` from now; it moves at the next prescaler edge.
static void pc_run_from(pc_timer_t *pt, uint32_t phase)
{
	uint64_t k = (avr->cycle - prescaler_origin) / pt->pre;
	pt->anchor = prescaler_origin + k * pt->pre; // the last edge at or before now
	pt->anchor_phase = phase;
	avr_cycle_timer_cancel(avr, pc_event, pt);
	uint64_t next = pc_next_event(pt, pt->anchor, phase);
	avr_cycle_timer_register(avr, next - avr->cycle, pc_event, pt);
}

// After a write to TCCRnA/TCCRnB: enter, leave or re-time the phase-correct model.
static void pc_update(pc_timer_t *pt)
{
	avr_timer_t *t = pt->t;
	uint8_t mode = avr_regbit_get_array(avr, t->wgm, ARRAY_SIZE(t->wgm));
	uint8_t cs = avr_regbit_get_array(avr, t->cs, ARRAY_SIZE(t->cs));
	int want = mode >= 1 && mode <= 3 && cs && t->cs_div[cs] != AVR_TIMER_EXTCLK_CHOOSE;
	uint32_t top = want ? (0x100u << (mode - 1)) - 1u : 0;
	uint32_t pre = want ? 1u << t->cs_div[cs] : 0;
	if (pt->on && want && top == pt->top && pre == pt->pre)
		return; // COM bits or the like: the counter goes on
	int was_on = pt->on;
	pc_stop(pt);
	if (!want)
		return;
	uint32_t v = reg16(t->r_tcnt, t->r_tcnth);
	uint32_t phase;
	if (pt->frozen && top == pt->top && v == pc_tri(pt, pt->frozen_phase))
		phase = pt->frozen_phase; // restarted where it stopped, same direction
	else
		phase = v <= top ? v : v % (2 * top); // counting up from the register's value
	if (!was_on) // entering from a mode without buffering: the registers are current
		for (int i = 0; i < AVR_TIMER_COMP_COUNT; i++)
			if (t->comp[i].r_ocr)
				pt->ocr[i] = reg16(t->comp[i].r_ocr, t->comp[i].r_ocrh);
	pt->top = top;
	pt->pre = pre;
	pt->on = 1;
	pt->frozen = 0;
	pc_run_from(pt, phase);
}

static pc_hook_t *pc_hook_of(void *param) { return (pc_hook_t *)param; }

static void pc_ctl_write(avr_t *a, avr_io_addr_t addr, uint8_t v, void *param)
{
	pc_hook_t *h = pc_hook_of(param);
	if (h->w)
		h->w(a, addr, v, h->w_param);
	else
		a->data[addr] = v;
	pc_update(h->pt);
}

static void pc_tcnt_write(avr_t *a, avr_io_addr_t addr, uint8_t v, void *param)
{
	pc_hook_t *h = pc_hook_of(param);
	pc_timer_t *pt = h->pt;
	if (!pt->on) {
		if (h->w)
			h->w(a, addr, v, h->w_param);
		else
			a->data[addr] = v;
		return;
	}
	a->data[addr] = v; // the low byte; the high byte was written before it (TEMP)
	uint32_t phase_now = pc_phase_at(pt, a->cycle);
	uint32_t nv = reg16(pt->t->r_tcnt, pt->t->r_tcnth);
	if (nv > pt->top)
		nv %= 2 * pt->top;
	int down = phase_now > pt->top;
	uint32_t phase = down && nv > 0 && nv < pt->top ? 2 * pt->top - nv : nv;
	pc_run_from(pt, phase);
	pt->block_edge = pt->anchor + pt->pre;
}

static uint8_t pc_tcnt_read(avr_t *a, avr_io_addr_t addr, void *param)
{
	pc_hook_t *h = pc_hook_of(param);
	pc_timer_t *pt = h->pt;
	if (!pt->on)
		return h->r ? h->r(a, addr, h->r_param) : a->data[addr];
	uint32_t v = pc_tri(pt, pc_phase_at(pt, a->cycle));
	a->data[pt->t->r_tcnt] = (uint8_t)v;
	if (pt->t->r_tcnth)
		a->data[pt->t->r_tcnth] = (uint8_t)(v >> 8); // TCNTnH reads the TEMP copy
	return a->data[addr];
}

static void pc_hook(pc_timer_t *pt, avr_io_addr_t addr, avr_io_write_t w, int read_too)
{
	for (int i = 0; i < pc_hook_count; i++)
		if (pc_hooks[i].addr == addr)
			return; // TCCRnB holds both WGMn2/3 and CSn: one hook
	if (pc_hook_count == (int)ARRAY_SIZE(pc_hooks))
		die(2, "too many timer register hooks");
	pc_hook_t *h = &pc_hooks[pc_hook_count++];
	int io = AVR_DATA_TO_IO(addr);
	h->pt = pt;
	h->addr = addr;
	h->w = avr->io[io].w.c;
	h->w_param = avr->io[io].w.param;
	avr->io[io].w.c = w;
	avr->io[io].w.param = h;
	if (read_too) {
		h->r = avr->io[io].r.c;
		h->r_param = avr->io[io].r.param;
		avr->io[io].r.c = pc_tcnt_read;
		avr->io[io].r.param = h;
	}
}

static void pc_install(void)
{
	prescaler_origin = avr->cycle;
	if (!pc_model)
		return;
	for (avr_io_t *io = avr->io_port; io; io = io->next) {
		if (strcmp(io->kind, "timer"))
			continue;
		avr_timer_t *t = (avr_timer_t *)io;
		if (!t->r_tcnth || !strchr("1345", t->name) || pc_count == (int)ARRAY_SIZE(pc_timers))
			continue; // the 16-bit timers
		for (int m = 1; m <= 3; m++) {
			if (t->wgm_op[m].kind != avr_timer_wgm_none)
				die(2, "timer%c WGM %d is already modelled by this libsimavr", t->name, m);
			t->wgm_op[m].kind = PC_INERT_KIND;
			t->wgm_op[m].size = (uint32_t)(7 + m);
		}
		pc_timer_t *pt = &pc_timers[pc_count++];
		memset(pt, 0, sizeof *pt);
		pt->t = t;
		pc_hook(pt, t->wgm[0].reg, pc_ctl_write, 0);
		pc_hook(pt, t->wgm[2].reg, pc_ctl_write, 0);
		pc_hook(pt, t->cs[0].reg, pc_ctl_write, 0);
		pc_hook(pt, t->r_tcnt, pc_tcnt_write, 1);
	}
	if (pc_count != 4)
		die(2, "expected the 4 16-bit timers of the ATmega2560, found %d", pc_count);
}

static void pc_reset(void)
{
	prescaler_origin = avr->cycle;
	for (int i = 0; i < pc_count; i++) {
		avr_cycle_timer_cancel(avr, pc_event, &pc_timers[i]);
		pc_timers[i].on = 0;
		pc_timers[i].frozen = 0;
		pc_timers[i].block_edge = 0;
	}
}

// The RESET pin (the board's DTR pulse on open, the lockstep host's reset op): an
// external reset, so MCUSR reads EXTRF as on the chip (it keeps its bits until software
// clears them, and the firmware clears them at boot). avr_reset leaves MCUSR clear, which
// made such a reset report cause 0x00 in HELLO, like no known reset source.
static void chip_reset(void)
{
	avr_reset(avr);
	avr_regbit_setto(avr, avr->reset_flags.extrf, 1);
	pc_reset();
	avr->pc = avr->reset_pc;
	rx_tx_reset();
	boot_reset_count++;
}

static void setup_chip(void)
{
	avr_global_logger_set(quiet_logger);
	avr = avr_make_mcu_by_name("atmega2560");
	if (!avr)
		die(2, "libsimavr has no atmega2560 core");
	avr_init(avr);
	avr->frequency = F_CPU_HZ;
	avr->log = LOG_ERROR;
	avr->sleep = no_sleep;

	if (opt.firmware) {
		if (has_suffix(opt.firmware, ".hex") || has_suffix(opt.firmware, ".ihex")) {
			load_hex(opt.firmware, 0);
		} else {
			elf_firmware_t fw;
			memset(&fw, 0, sizeof fw);
			if (elf_read_firmware(opt.firmware, &fw) != 0)
				die(2, "cannot read ELF '%s'", opt.firmware);
			avr_load_firmware(avr, &fw);
			avr->frequency = F_CPU_HZ; // the board's crystal, whatever the ELF says
		}
	}
	if (opt.flash_image)
		load_flash_image();
	if (opt.bootloader)
		load_hex(opt.bootloader, 1);
	if (opt.flash_image) {
		flash_saved = malloc(avr->flashend + 1);
		if (!flash_saved)
			die(2, "out of memory");
		memcpy(flash_saved, avr->flash, avr->flashend + 1);
	}
	// Code may legitimately run anywhere in flash (bootloader, erased 0xFFFF words).
	avr->codeend = avr->flashend;

	uint32_t flags = 0;
	avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
	uart_in_irq = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
	avr_irq_t *out = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT);
	if (!uart_in_irq || !out)
		die(2, "UART0 IRQs not found");
	avr_irq_register_notify(out, on_uart_tx, NULL);
	for (avr_io_t *io = avr->io_port; io; io = io->next)
		if (!strcmp(io->kind, "uart") && ((avr_uart_t *)io)->name == '0')
			uart0 = (avr_uart_t *)io;
	if (!uart0)
		die(2, "UART0 module not found");
	pc_install();
	rx_tx_reset();
}

// ---- CPU stepping -------------------------------------------------------------

static int halted; // interrupts off and jumping to itself, watchdog off: nothing can run again

static int cpu_state(void)
{
	if (halted)
		return VM_STATE_HALTED;
	switch (avr->state) {
	case cpu_Sleeping:
		return VM_STATE_SLEEPING;
	case cpu_Done:
		return VM_STATE_DONE;
	case cpu_Crashed:
		return VM_STATE_CRASHED;
	case cpu_Running:
		return VM_STATE_RUNNING;
	default:
		return VM_STATE_CRASHED;
	}
}

static int cpu_dead(void)
{
	int s = cpu_state();
	return s == VM_STATE_DONE || s == VM_STATE_CRASHED || s == VM_STATE_HALTED;
}

static avr_cycle_count_t window_end(avr_t *a, avr_cycle_count_t when, void *param)
{
	(void)a;
	(void)when;
	(void)param;
	return 0;
}

// Where the harness's time goes (--stats): kept per instruction/sleep, so cheap.
static struct {
	uint64_t requests;
	uint64_t instructions;  // avr_run_one calls
	uint64_t cycles;        // simulated in run_until
	uint64_t asleep_cycles; // of which skipped in SLEEP, straight to the next cycle timer
	uint64_t sleeps;        // sleep fast-forwards (one per cycle-timer event while asleep)
	uint64_t timer_runs;    // calls into avr_cycle_timer_process with a timer due
	uint64_t sim_ns;        // wall time inside run_until (lockstep)
	uint64_t reply_ns;      // wall time encoding and writing replies
	uint64_t wait_ns;       // wall time from a reply written to the next request read
} stats;

static uint64_t mono_ns(void)
{
	struct timespec ts;
	clock_gettime(CLOCK_MONOTONIC, &ts);
	return (uint64_t)ts.tv_sec * 1000000000ull + (uint64_t)ts.tv_nsec;
}

static uint64_t cpu_ns(void)
{
	struct timespec ts;
	clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
	return (uint64_t)ts.tv_sec * 1000000000ull + (uint64_t)ts.tv_nsec;
}

static uint64_t pc_events_total(void)
{
	uint64_t n = 0;
	for (int i = 0; i < pc_count; i++)
		n += pc_timers[i].events;
	return n;
}

static void print_stats(void)
{
	fprintf(stderr,
		"STATS requests=%llu instructions=%llu cycles=%llu asleep_cycles=%llu sleeps=%llu "
		"timer_runs=%llu pc_events=%llu sim_ns=%llu reply_ns=%llu wait_ns=%llu cpu_ns=%llu\n",
		(unsigned long long)stats.requests, (unsigned long long)stats.instructions,
		(unsigned long long)stats.cycles, (unsigned long long)stats.asleep_cycles,
		(unsigned long long)stats.sleeps, (unsigned long long)stats.timer_runs,
		(unsigned long long)pc_events_total(),
		(unsigned long long)stats.sim_ns, (unsigned long long)stats.reply_ns,
		(unsigned long long)stats.wait_ns, (unsigned long long)cpu_ns());
}

// One step of simavr 1.6's avr_callback_run_raw, inlined: run one instruction (or
// fast-forward a SLEEP to the next cycle timer), run the cycle timers that are due,
// service interrupts. Same operations in the same order, so cycle-for-cycle the same
// machine; what it saves is the indirect call and a call into the timer pool for
// every instruction when no timer is due (the pool's head says when the next one is).
// One difference: a SLEEP fast-forward never lands more than one cycle past `target`,
// the window end (see run_until).
static inline void step(uint64_t target)
{
	avr_flashaddr_t new_pc = avr->pc;
	if (avr->state == cpu_Running) {
		new_pc = avr_run_one(avr);
		stats.instructions++;
	}
	avr_cycle_count_t sleep;
	avr_cycle_timer_slot_p t = avr->cycle_timers.timer;
	if (t && t->when > avr->cycle) {
		// avr_cycle_timer_process's own early exit, including its side effect.
		sleep = t->when - avr->cycle;
		avr_cycle_count_t run = sleep < avr->run_cycle_limit ? sleep : avr->run_cycle_limit;
		avr->run_cycle_count = run ? run : 1;
	} else {
		sleep = avr_cycle_timer_process(avr);
		stats.timer_runs++;
	}
	avr->pc = new_pc;
	if (avr->state == cpu_Sleeping) {
		if (!avr->sreg[S_I]) {
			avr->state = cpu_Done; // "sleeping with interrupts off"
			return;
		}
		// A SLEEP that ends on the window's last cycle runs the pool in this very step,
		// window_end included, so `sleep` reaches the timer after it, possibly
		// thousands of cycles into the next window: the next request's RX bytes would
		// then start that late (their `not_before` is the window start). Clamp to
		// target + 1, where a SLEEP woken by window_end lands anyway.
		if (avr->cycle + sleep > target)
			sleep = target > avr->cycle ? target - avr->cycle : 0;
		avr->sleep(avr, sleep);
		avr->cycle += 1 + sleep;
		stats.sleeps++;
		stats.asleep_cycles += 1 + sleep;
	}
	if ((avr->state == cpu_Running || avr->state == cpu_Sleeping) && avr->interrupt_state)
		avr_service_interrupts(avr);
}

// Run until the cycle counter reaches `target` (overshoot: at most one instruction).
static void run_until(uint64_t target)
{
	if (cpu_dead() || avr->cycle >= target)
		return;
	// A timer at the window end stops a SLEEP from skipping past it (and step()
	// clamps the one SLEEP that window_end cannot stop: the one it fires during).
	avr_cycle_timer_register(avr, target - avr->cycle, window_end, NULL);
	uint64_t c0 = avr->cycle;
	while (avr->cycle < target) {
		avr_flashaddr_t pc = avr->pc;
		step(target);
		if (avr->state != cpu_Running && avr->state != cpu_Sleeping)
			break;
		if (avr->pc == pc && !avr->sreg[S_I] && avr->state == cpu_Running &&
		    !(avr->data[R_WDTCSR] & 0x08)) {
			halted = 1;
			break;
		}
	}
	stats.cycles += avr->cycle - c0;
}

// ---- lockstep mode ------------------------------------------------------------

static int read_full(void *buf, size_t n)
{
	size_t got = fread(buf, 1, n, stdin);
	return got == n ? 0 : -1;
}

static uint16_t le16(const uint8_t *p) { return (uint16_t)(p[0] | (p[1] << 8)); }
static uint32_t le32(const uint8_t *p)
{
	return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) |
	       ((uint32_t)p[3] << 24);
}
static void put16(uint8_t *p, uint16_t v)
{
	p[0] = (uint8_t)v;
	p[1] = (uint8_t)(v >> 8);
}
static void put32(uint8_t *p, uint32_t v)
{
	for (int i = 0; i < 4; i++)
		p[i] = (uint8_t)(v >> (8 * i));
}
static void put64(uint8_t *p, uint64_t v)
{
	for (int i = 0; i < 8; i++)
		p[i] = (uint8_t)(v >> (8 * i));
}

static void write_reply(int want_regs)
{
	// A stopped CPU leaves its UART shifting out what it was given: deliver it all.
	uint32_t n_tx = cpu_dead() ? tx.count : 0;
	while (n_tx < tx.count && tx.ev[(tx.head + n_tx) % TX_PENDING_CAP].cycle <= avr->cycle)
		n_tx++;
	uint8_t h[VM_REPLY_HEADER_LEN];
	h[0] = VM_REPLY_MAGIC;
	h[1] = (uint8_t)cpu_state();
	h[2] = want_regs ? VM_REPLY_HAS_REGS : 0;
	h[3] = 0;
	put64(h + 4, avr->cycle);
	put32(h + 12, avr->pc);
	put32(h + 16, n_tx);
	put32(h + 20, (uint32_t)rx.dropped);
	put32(h + 24, rx.count + (uint32_t)rx.in_flight);
	put32(h + 28, (uint32_t)boot_reset_count);
	fwrite(h, 1, sizeof h, stdout);
	for (uint32_t i = 0; i < n_tx; i++) {
		tx_event_t *e = &tx.ev[tx.head];
		uint8_t rec[9];
		put64(rec, e->cycle);
		rec[8] = e->byte;
		fwrite(rec, 1, sizeof rec, stdout);
		tx.head = (tx.head + 1) % TX_PENDING_CAP;
		tx.count--;
	}
	if (want_regs) {
		uint8_t l[2];
		put16(l, IO_SNAPSHOT_LEN);
		fwrite(l, 1, 2, stdout);
		fwrite(avr->data + IO_SNAPSHOT_BASE, 1, IO_SNAPSHOT_LEN, stdout);
	}
	fflush(stdout);
}

static int lockstep_loop(void)
{
	static uint8_t chunk[65536];
	uint64_t nominal = avr->cycle; // window boundaries never drift with overshoot
	uint64_t t_replied = mono_ns();
	for (;;) {
		uint8_t op;
		if (stop_signal)
			return 0;
		if (read_full(&op, 1) != 0)
			return stop_signal ? 0 : 0; // EOF: the host went away
		if (op == VM_OP_QUIT)
			return 0;
		stats.requests++;
		if (op == VM_OP_RESET) {
			chip_reset();
			halted = 0;
			nominal = avr->cycle;
			write_reply(0);
			t_replied = mono_ns();
			continue;
		}
		if (op != VM_OP_ADVANCE) {
			fprintf(stderr, "virtual_mega: protocol error: unknown op 0x%02x\n", op);
			return 1;
		}
		uint8_t h[7];
		if (read_full(h, sizeof h) != 0)
			return 1;
		uint8_t flags = h[0];
		uint16_t n_chunks = le16(h + 1);
		uint32_t cycles = le32(h + 3);
		for (uint16_t c = 0; c < n_chunks; c++) {
			uint8_t ch[6];
			if (read_full(ch, sizeof ch) != 0)
				return 1;
			uint32_t off = le32(ch);
			uint16_t len = le16(ch + 4);
			if (read_full(chunk, len) != 0)
				return 1;
			for (uint16_t i = 0; i < len; i++)
				if (rx_enqueue(chunk[i], nominal + off) != 0) {
					fprintf(stderr, "virtual_mega: RX queue full\n");
					return 1;
				}
		}
		nominal += cycles;
		uint64_t t_req = mono_ns();
		stats.wait_ns += t_req - t_replied;
		run_until(nominal);
		uint64_t t_run = mono_ns();
		stats.sim_ns += t_run - t_req;
		write_reply(flags & VM_ADV_WANT_REGS);
		t_replied = mono_ns();
		stats.reply_ns += t_replied - t_run;
	}
}

// ---- real-time mode -------------------------------------------------------------

static uint32_t speed_to_baud(speed_t s)
{
	static const struct {
		speed_t s;
		uint32_t b;
	} t[] = {{B1200, 1200},       {B2400, 2400},       {B4800, 4800},
		 {B9600, 9600},       {B19200, 19200},     {B38400, 38400},
		 {B57600, 57600},     {B115200, 115200},   {B230400, 230400},
		 {B460800, 460800},   {B500000, 500000},   {B576000, 576000},
		 {B921600, 921600},   {B1000000, 1000000}, {B1152000, 1152000},
		 {B1500000, 1500000}, {B2000000, 2000000}};
	for (size_t i = 0; i < sizeof t / sizeof t[0]; i++)
		if (t[i].s == s)
			return t[i].b;
	return 0;
}

static uint32_t garble_state = 0x9E3779B9u; // fixed seed: reproducible garbage

static uint8_t garble(uint8_t b)
{
	garble_state ^= garble_state << 13;
	garble_state ^= garble_state >> 17;
	garble_state ^= garble_state << 5;
	return (uint8_t)(b ^ (garble_state | 1));
}

// --heartbeat: word 0 = the host loop's last tick wake-up (CLOCK_MONOTONIC ns, one
// aligned uint64 store by the loop; 0 = no loop attached), word 1 = the loop's period
// (ns; 0 = unknown). Word 0 older than --hold-after-us while a client is attached = the
// loop is stalled: the chip is held, like a debugger halt. The wall time dropped at the
// end of a hold is the held time rounded up to whole loop periods, so the firmware's
// tick keeps its phase against the loop's grid (which skips whole periods).
static const volatile uint64_t *heartbeat;

static void map_heartbeat(const char *path)
{
	int fd = open(path, O_RDONLY | O_CLOEXEC);
	struct stat st;
	if (fd < 0 || fstat(fd, &st) != 0)
		die(2, "--heartbeat '%s': %s", path, strerror(errno));
	if (st.st_size < (off_t)(2 * sizeof(uint64_t)))
		die(2, "--heartbeat '%s': %lld bytes, need 16", path, (long long)st.st_size);
	void *m = mmap(NULL, 2 * sizeof(uint64_t), PROT_READ, MAP_SHARED, fd, 0);
	if (m == MAP_FAILED)
		die(2, "--heartbeat '%s': mmap: %s", path, strerror(errno));
	close(fd);
	heartbeat = (const volatile uint64_t *)m;
}

static int realtime_loop(int master, int watch, int *exit_code)
{
	const uint64_t quantum_cycles = (uint64_t)opt.quantum_us * F_CPU_HZ / 1000000u;
	const uint64_t cap_cycles = (uint64_t)opt.max_catchup_us * F_CPU_HZ / 1000000u;
	const uint64_t hold_after_ns = (uint64_t)opt.hold_after_us * 1000u;
	const struct timespec hold_step = {.tv_sec = 0, .tv_nsec = 50000};
	uint64_t slips = 0, slipped_cycles = 0;
	uint64_t holds = 0, held_ns = 0, hold_start = 0;
	int holding = 0;
	uint64_t t0 = mono_ns();
	uint64_t c0 = avr->cycle;
	uint64_t last_flash_check = t0;
	int client = 0;
	int open_count = 0;
	static uint8_t out[8192];
	size_t out_len = 0;

	for (;;) {
		if (stop_signal) {
			*exit_code = 0;
			printf("STATUS stopped signal=%d cycle=%llu slips=%llu slipped_us=%llu "
			       "holds=%llu held_us=%llu rx_dropped=%llu\n",
			       (int)stop_signal, (unsigned long long)avr->cycle,
			       (unsigned long long)slips,
			       (unsigned long long)(slipped_cycles * 1000000u / F_CPU_HZ),
			       (unsigned long long)holds, (unsigned long long)(held_ns / 1000u),
			       (unsigned long long)rx.dropped);
			return 0;
		}
		// Client attach/detach from inotify open/close events on the slave: a close
		// and re-open within one quantum still counts as a new open (DTR pulse).
		int opened = 0;
		for (;;) {
			char evbuf[4096] __attribute__((aligned(__alignof__(struct inotify_event))));
			ssize_t n = read(watch, evbuf, sizeof evbuf);
			if (n <= 0)
				break;
			for (char *q = evbuf; q < evbuf + n;) {
				struct inotify_event *ev = (struct inotify_event *)q;
				if (ev->mask & IN_OPEN) {
					open_count++;
					opened = 1;
				}
				if ((ev->mask & (IN_CLOSE_WRITE | IN_CLOSE_NOWRITE)) && open_count > 0)
					open_count--;
				q += sizeof *ev + ev->len;
			}
		}
		struct pollfd p = {.fd = master, .events = POLLIN};
		poll(&p, 1, 0);
		int now_client = open_count > 0 || opened;
		if (opened) {
			out_len = 0;
			if (opt.reset_on_open) {
				// The board's DTR pulse: hold the chip in reset briefly so the
				// client's open() (which flushes input) finishes before boot.
				chip_reset();
				halted = 0;
				struct timespec hold = {.tv_sec = opt.reset_hold_ms / 1000,
							.tv_nsec = (long)(opt.reset_hold_ms % 1000) * 1000000L};
				nanosleep(&hold, NULL);
				t0 = mono_ns();
				c0 = avr->cycle;
			}
			printf("CLIENT open\n");
			fflush(stdout);
		} else if (client && !now_client) {
			out_len = 0;
			printf("CLIENT closed\n");
			fflush(stdout);
		}
		client = now_client;
		int garbling = 0;
		if (client && opt.baud_check) {
			struct termios tio;
			if (tcgetattr(master, &tio) == 0) {
				uint32_t host = speed_to_baud(cfgetospeed(&tio));
				uint32_t fw = uart_baud();
				garbling = host == 0 || (host > fw ? host - fw : fw - host) * 100 > 5 * fw;
			}
		}
		if (client && (p.revents & POLLIN)) {
			uint8_t in[512];
			uint32_t room = RX_QUEUE_CAP - rx.count;
			ssize_t n = read(master, in, room < sizeof in ? room : sizeof in);
			for (ssize_t i = 0; i < n; i++)
				rx_enqueue(garbling ? garble(in[i]) : in[i], avr->cycle);
		}

		uint64_t now = mono_ns();
		if (opened)
			holding = 0; // the reset restarted the clock; nothing left to drop
		if (heartbeat) {
			uint64_t hb = *heartbeat;
			int stale = client && hb != 0 && now > hb + hold_after_ns;
			if (stale && !holding) {
				holding = 1;
				hold_start = now;
			} else if (!stale && holding) {
				// The loop is back: drop the held wall time (simulated time never
				// compresses), like a slip but counted apart.
				uint64_t d = now - hold_start, period = heartbeat[1];
				if (period)
					d = (d + period - 1) / period * period;
				holding = 0;
				holds++;
				held_ns += d;
				c0 -= d * (F_CPU_HZ / 1000000u) / 1000u; // (c0 is modular, like target)
				printf("HOLD held_us=%llu cycle=%llu\n", (unsigned long long)(d / 1000u),
				       (unsigned long long)avr->cycle);
				fflush(stdout);
			}
		}
		if (holding) {
			// Halted: the pty is still served (input queued, output flushed above).
			if (out_len) {
				ssize_t w = write(master, out, out_len);
				if (w > 0) {
					memmove(out, out + w, out_len - (size_t)w);
					out_len -= (size_t)w;
				}
			}
			nanosleep(&hold_step, NULL);
			continue;
		}
		// (After a drop rounded up to whole periods, target lies behind: the chip waits.)
		uint64_t target = c0 + (now - t0) * (F_CPU_HZ / 1000000u) / 1000u;
		if (target > avr->cycle + cap_cycles + quantum_cycles) {
			// Host stall: never compress simulated time to catch up; drop the excess.
			// With a loop attached (heartbeat with its period), in whole loop periods
			// as for a hold, so the firmware's tick keeps its phase to the loop's grid.
			uint64_t excess = target - (avr->cycle + cap_cycles + quantum_cycles);
			uint64_t period_cycles = heartbeat && heartbeat[0]
							 ? heartbeat[1] * (F_CPU_HZ / 1000000u) / 1000u
							 : 0;
			if (period_cycles)
				excess = (excess + period_cycles - 1) / period_cycles * period_cycles;
			slips++;
			slipped_cycles += excess;
			c0 -= excess;
			target -= excess;
		}
		run_until(target);

		while (tx.count && (tx.ev[tx.head].cycle <= avr->cycle || cpu_dead())) {
			uint8_t b = tx.ev[tx.head].byte;
			tx.head = (tx.head + 1) % TX_PENDING_CAP;
			tx.count--;
			if (client && out_len < sizeof out)
				out[out_len++] = garbling ? garble(b) : b;
		}
		if (out_len) {
			ssize_t w = write(master, out, out_len);
			if (w > 0) {
				memmove(out, out + w, out_len - (size_t)w);
				out_len -= (size_t)w;
			}
		}

		if (cpu_dead()) {
			static const char *names[] = {"running", "sleeping", "done", "crashed", "halted"};
			int s = cpu_state();
			printf("STATUS %s cycle=%llu pc=0x%x slips=%llu\n", names[s],
			       (unsigned long long)avr->cycle, avr->pc, (unsigned long long)slips);
			fflush(stdout);
			*exit_code = s == VM_STATE_DONE ? VM_EXIT_DONE
				     : s == VM_STATE_HALTED ? VM_EXIT_HALTED
							     : VM_EXIT_CRASHED;
			return 0;
		}

		if (opt.flash_image && now - last_flash_check > 500000000ull) {
			last_flash_check = now;
			save_flash_image();
		}

		uint64_t wake = t0 + (avr->cycle - c0 + quantum_cycles) * 1000u / (F_CPU_HZ / 1000000u);
		struct timespec ts = {.tv_sec = (time_t)(wake / 1000000000ull),
				      .tv_nsec = (long)(wake % 1000000000ull)};
		clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, NULL);
	}
}

// ---- main ---------------------------------------------------------------------

static void usage(void)
{
	fputs("usage: virtual_mega [--lockstep | --realtime] [options] [FIRMWARE.elf|.hex]\n"
	      "  --bootloader HEX       load a bootloader and start at its address (BOOTRST)\n"
	      "  --flash-image FILE     keep flash in FILE between runs\n"
	      "  --no-reset-on-open     real time: do not reset when a client opens the pty\n"
	      "  --reset-hold-ms N      real time: reset pulse length on open (default 20)\n"
	      "  --no-baud-check        real time: do not garble on a baud mismatch\n"
	      "  --no-overrun-model     allow simavr's 64-byte RX FIFO (real chip: 2)\n"
	      "  --simavr-timers        leave WGM 1-3 of the 16-bit timers to libsimavr (comparison)\n"
	      "  --stats                on exit, print a STATS line (time and work split) to stderr\n"
	      "  --quantum-us N         real time: wall-clock sync quantum (default 150)\n"
	      "  --max-catchup-us N     real time: catch-up cap after a stall (default 1000)\n"
	      "  --heartbeat FILE       real time: hold the chip while the host loop's heartbeat\n"
	      "                         (uint64 CLOCK_MONOTONIC ns at offset 0, 0 = none) is stale;\n"
	      "                         uint64 at offset 8: the loop's period in ns (0 = unknown)\n"
	      "  --hold-after-us N      real time: heartbeat age that holds (default 2250)\n",
	      stderr);
}

static uint32_t parse_u32(const char *name, const char *s, uint32_t lo, uint32_t hi)
{
	char *end;
	errno = 0;
	unsigned long v = strtoul(s, &end, 0);
	if (errno || *end || !*s || v < lo || v > hi)
		die(2, "%s: expected an integer in [%u, %u], got '%s'", name, lo, hi, s);
	return (uint32_t)v;
}

int main(int argc, char **argv)
{
	enum {
		O_LOCKSTEP = 256,
		O_REALTIME,
		O_BOOT,
		O_IMAGE,
		O_NORESET,
		O_HOLD,
		O_NOBAUD,
		O_NOOVR,
		O_QUANTUM,
		O_CATCHUP,
		O_STATS,
		O_SIMTIMERS,
		O_HEARTBEAT,
		O_HOLDAFTER
	};
	static const struct option lo[] = {{"lockstep", no_argument, 0, O_LOCKSTEP},
					   {"realtime", no_argument, 0, O_REALTIME},
					   {"bootloader", required_argument, 0, O_BOOT},
					   {"flash-image", required_argument, 0, O_IMAGE},
					   {"no-reset-on-open", no_argument, 0, O_NORESET},
					   {"reset-hold-ms", required_argument, 0, O_HOLD},
					   {"no-baud-check", no_argument, 0, O_NOBAUD},
					   {"no-overrun-model", no_argument, 0, O_NOOVR},
					   {"quantum-us", required_argument, 0, O_QUANTUM},
					   {"max-catchup-us", required_argument, 0, O_CATCHUP},
					   {"stats", no_argument, 0, O_STATS},
					   {"simavr-timers", no_argument, 0, O_SIMTIMERS},
					   {"heartbeat", required_argument, 0, O_HEARTBEAT},
					   {"hold-after-us", required_argument, 0, O_HOLDAFTER},
					   {"help", no_argument, 0, 'h'},
					   {0, 0, 0, 0}};
	int c;
	while ((c = getopt_long(argc, argv, "h", lo, NULL)) != -1) {
		switch (c) {
		case O_LOCKSTEP: opt.mode = MODE_LOCKSTEP; break;
		case O_REALTIME: opt.mode = MODE_REALTIME; break;
		case O_BOOT: opt.bootloader = optarg; break;
		case O_IMAGE: opt.flash_image = optarg; break;
		case O_NORESET: opt.reset_on_open = 0; break;
		case O_HOLD: opt.reset_hold_ms = parse_u32("--reset-hold-ms", optarg, 0, 5000); break;
		case O_NOBAUD: opt.baud_check = 0; break;
		case O_NOOVR: opt.overrun_model = 0; break;
		case O_QUANTUM: opt.quantum_us = parse_u32("--quantum-us", optarg, 10, 100000); break;
		case O_CATCHUP:
			opt.max_catchup_us = parse_u32("--max-catchup-us", optarg, 0, 10000000);
			break;
		case O_STATS: opt.stats = 1; break;
		case O_SIMTIMERS: pc_model = 0; break;
		case O_HEARTBEAT: opt.heartbeat = optarg; break;
		case O_HOLDAFTER:
			opt.hold_after_us = parse_u32("--hold-after-us", optarg, 100, 10000000);
			break;
		case 'h': usage(); return 0;
		default: usage(); return 2;
		}
	}
	if (optind < argc)
		opt.firmware = argv[optind++];
	if (optind < argc)
		die(2, "unexpected argument '%s'", argv[optind]);
	if (!opt.firmware && !opt.bootloader && !opt.flash_image)
		die(2, "no firmware: give FIRMWARE, --bootloader or --flash-image");

	struct sigaction sa;
	memset(&sa, 0, sizeof sa);
	sa.sa_handler = on_signal; // no SA_RESTART: a blocking read returns EINTR
	sigaction(SIGINT, &sa, NULL);
	sigaction(SIGTERM, &sa, NULL);
	signal(SIGPIPE, SIG_IGN);

	setup_chip();
	int rc = 0;
	if (opt.mode == MODE_LOCKSTEP) {
		static char obuf[1 << 16];
		setvbuf(stdout, obuf, _IOFBF, sizeof obuf);
		rc = lockstep_loop();
	} else {
		prctl(PR_SET_TIMERSLACK, 1UL);
		if (opt.heartbeat)
			map_heartbeat(opt.heartbeat);
		int master, slave;
		if (openpty(&master, &slave, NULL, NULL, NULL) != 0)
			die(2, "openpty: %s", strerror(errno));
		struct termios tio;
		tcgetattr(slave, &tio);
		cfmakeraw(&tio);
		cfsetspeed(&tio, B1000000);
		tcsetattr(slave, TCSANOW, &tio);
		// Our slave fd is closed so that nothing but a client holds the pty open;
		// the client's open() is the board's DTR auto-reset.
		const char *path = ttyname(slave);
		if (!path)
			die(2, "ttyname: %s", strerror(errno));
		close(slave);
		int watch = inotify_init1(IN_NONBLOCK | IN_CLOEXEC);
		if (watch < 0 || inotify_add_watch(watch, path, IN_OPEN | IN_CLOSE) < 0)
			die(2, "inotify on %s: %s", path, strerror(errno));
		printf("PTY %s\n", path);
		fflush(stdout);
		fcntl(master, F_SETFL, fcntl(master, F_GETFL) | O_NONBLOCK);
		int code = 0;
		realtime_loop(master, watch, &code);
		close(watch);
		close(master);
		rc = code;
	}
	save_flash_image();
	fflush(stdout);
	if (opt.stats)
		print_stats();
	avr_terminate(avr);
	return rc;
}
