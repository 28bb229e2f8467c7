// Lockstep protocol constants of the virtual Mega harness (docs/virtual_mega.md).
// All integers little-endian.
#ifndef VIRTUAL_MEGA_H
#define VIRTUAL_MEGA_H

// Requests (host -> harness, on stdin).
#define VM_OP_ADVANCE 'A' // u8 flags, u16 n_chunks, u32 cycles, chunks{u32 offset, u16 len, bytes}
#define VM_OP_RESET 'R'   // chip reset (as the RESET pin); replies like an advance of 0 cycles
#define VM_OP_QUIT 'Q'    // exit cleanly (also on EOF)
#define VM_ADV_WANT_REGS 0x01

// Reply (harness -> host, on stdout): a 32-byte header, n_tx records of 9 bytes
// {u64 cycle, u8 byte}, then if flagged u16 length + IO space snapshot from 0x20.
#define VM_REPLY_MAGIC 'a'
#define VM_REPLY_HEADER_LEN 32
#define VM_REPLY_HAS_REGS 0x01

enum {
	VM_STATE_RUNNING = 0,
	VM_STATE_SLEEPING = 1,
	VM_STATE_DONE = 2,    // SLEEP with interrupts disabled (simavr cpu_Done)
	VM_STATE_CRASHED = 3, // simavr cpu_Crashed (bad PC, stack beyond RAMEND...)
	VM_STATE_HALTED = 4,  // jump-to-self with interrupts off and watchdog off
};

// Real-time mode exit codes (0: stopped by signal; 2: bad arguments / load error).
#define VM_EXIT_DONE 3
#define VM_EXIT_CRASHED 4
#define VM_EXIT_HALTED 5

#endif
