//! The board's plan: where things are on QEMU's mps2-an386 (ARM's AN386 application note
//! and QEMU's hw/arm/mps2.c), and the watchdog's budget.
#![allow(dead_code)]

/// The hand's node id (LSS can change it; the stored id wins).
pub const NODE_ID: u8 = 16;

/// CMSDK APB UART0: data, state (bit 0 TX full, bit 1 RX full), control (bit 0 TX enable,
/// bit 1 RX enable), baud divider (at least 16).
pub const UART0: usize = 0x4000_4000;
pub const UART_DATA: usize = 0x00;
pub const UART_STATE: usize = 0x04;
pub const UART_CTRL: usize = 0x08;
pub const UART_BAUDDIV: usize = 0x10;
pub const UART_TX_FULL: u32 = 1 << 0;
pub const UART_RX_FULL: u32 = 1 << 1;

/// CMSDK APB watchdog: load, value, control (bit 0 INTEN: counting and the interrupt, bit 1
/// RESEN: the reset at the second expiry), interrupt clear (reloads), lock.
pub const WDOG: usize = 0x4000_8000;
pub const WDOG_LOAD: usize = 0x000;
pub const WDOG_CTRL: usize = 0x008;
pub const WDOG_INTCLR: usize = 0x00C;
pub const WDOG_LOCK: usize = 0xC00;
pub const WDOG_UNLOCK: u32 = 0x1ACC_E551;
pub const WDOG_INTEN: u32 = 1 << 0;
pub const WDOG_RESEN: u32 = 1 << 1;

/// The core clock and SysTick's (the AN386's 25 MHz).
pub const CLOCK_HZ: u32 = 25_000_000;

/// The watchdog's timeout, in the target's own (virtual) time while it serves a request:
/// in lock-step the target's time stands still while it waits for the host (the plant's
/// time is the host's), so the watchdog counts only while a request is served. 2 ms is 2
/// million instructions at QEMU's one per ns, 200 times the control tick's budget: a request
/// that takes that long is a hung loop.
pub const WATCHDOG_US: u32 = 2000;
pub const WATCHDOG_LOAD: u32 = CLOCK_HZ / 1_000_000 * WATCHDOG_US;

/// The parameter store, in SSRAM beyond the linker's regions (memory.x).
pub const NVM_BASE: usize = 0x2010_0000;
/// The reset record after it: a magic word (set at the first boot: RAM holds it across a
/// reset, not across power-on) and the cause of the next reset, which the crash handlers set.
pub const RESET_RECORD: usize = NVM_BASE + myohand_device::storage::NVM_SIZE;
pub const RECORD_MAGIC: u32 = 0x4D59_4F48; // "MYOH"
/// The record's causes (after the magic).
pub const CAUSE_NONE: u32 = 0;
pub const CAUSE_WATCHDOG: u32 = 1;
/// The stack is painted with this at reset; the high-water mark is where it stops.
pub const STACK_PAINT: u32 = 0x5AA5_C33C;
