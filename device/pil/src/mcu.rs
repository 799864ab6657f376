//! The hardware shell on the emulated mps2-an386: the UART, SysTick, the watchdog, the
//! parameter store in SSRAM, the stack paint and the crash handlers, around
//! `myohand_device::pil::Target`. The CMSDK peripherals are a handful of registers each and
//! no maintained crate drives them: written here, by address (board.rs).

use core::sync::atomic::{AtomicBool, Ordering};

use cortex_m::peripheral::syst::SystClkSource;
use cortex_m::peripheral::SYST;
use cortex_m_rt::{entry, exception, ExceptionFrame};
use myohand_device::budget::Bench;
use myohand_device::hand::{Hand, ResetCause};
use myohand_device::pil::{Action, Answer, Figures, Inject, Lines, SafeBy, Target, CR};
use myohand_device::storage::{NvmDevice, NvmError, NVM_SIZE, PAGE_SIZE};
use myohand_device::Node;

use crate::board::*;

#[allow(unsafe_code)] // a register of the board's memory map (board.rs)
fn read(addr: usize) -> u32 {
    // SAFETY: `addr` is a CMSDK peripheral register or the board's SSRAM (board.rs).
    unsafe { core::ptr::read_volatile(addr as *const u32) }
}

#[allow(unsafe_code)] // a register of the board's memory map (board.rs)
fn write(addr: usize, value: u32) {
    // SAFETY: as `read`.
    unsafe { core::ptr::write_volatile(addr as *mut u32, value) }
}

fn uart_init() {
    write(UART0 + UART_BAUDDIV, 16);
    write(UART0 + UART_CTRL, 0b11);
}

fn uart_put(b: u8) {
    while read(UART0 + UART_STATE) & UART_TX_FULL != 0 {}
    write(UART0 + UART_DATA, b as u32);
}

fn send(a: &Answer) {
    a.encode().as_bytes().iter().for_each(|&b| uart_put(b));
    if *a != Answer::Refused {
        uart_put(CR);
    }
}

/// The outputs in their safe state: a CR ends whatever line was being written, then the
/// safe line (the host brakes the motor, zero drive). Plain register writes, callable from
/// any handler.
fn safe_state(by: SafeBy) {
    uart_put(CR);
    send(&Answer::Safe(by));
}

fn watchdog_feed() {
    write(WDOG + WDOG_LOCK, WDOG_UNLOCK);
    write(WDOG + WDOG_INTCLR, 1);
    write(WDOG + WDOG_LOCK, 0);
}

/// Counting from reset (QEMU's CMSDK watchdog always counts): its interrupt (the NMI) at the
/// first expiry and the reset at the second.
fn watchdog_init() {
    write(WDOG + WDOG_LOCK, WDOG_UNLOCK);
    write(WDOG + WDOG_LOAD, WATCHDOG_LOAD);
    write(WDOG + WDOG_CTRL, WDOG_INTEN | WDOG_RESEN);
    write(WDOG + WDOG_LOCK, 0);
}

/// Waits for the host's next byte. The wait is fed while the hand is healthy (the last
/// control tick's drive kept the rules): in lock-step the target's time stands still while
/// the host steps the plant, so the wait is not the hand's. After a tick that broke them the
/// wait is not fed and the watchdog resets the board unless the next tick comes first.
fn next_byte(healthy: bool) -> u8 {
    let mut polls = 0u32;
    loop {
        if read(UART0 + UART_STATE) & UART_RX_FULL != 0 {
            return read(UART0 + UART_DATA) as u8;
        }
        polls = polls.wrapping_add(1);
        if healthy && polls % 256 == 0 {
            watchdog_feed();
        }
    }
}

/// The reset record (board.rs): the cause of this boot, and the watchdog resets so far.
fn boot_cause() -> (ResetCause, u32) {
    let (magic, cause, resets) = (read(RESET_RECORD), read(RESET_RECORD + 4), read(RESET_RECORD + 8));
    if magic != RECORD_MAGIC {
        // Power-on: the SSRAM holds nothing yet; the parameter store is erased flash.
        for a in (NVM_BASE..NVM_BASE + NVM_SIZE).step_by(4) {
            write(a, u32::MAX);
        }
        write(RESET_RECORD, RECORD_MAGIC);
        write(RESET_RECORD + 4, CAUSE_NONE);
        write(RESET_RECORD + 8, 0);
        return (ResetCause::PowerOn, 0);
    }
    write(RESET_RECORD + 4, CAUSE_NONE);
    if cause == CAUSE_WATCHDOG {
        let n = resets.saturating_add(1);
        write(RESET_RECORD + 8, n);
        return (ResetCause::Watchdog, n);
    }
    // A reset nothing recorded (the host's, QEMU's system_reset).
    (ResetCause::ResetPin, resets)
}

/// The watchdog will reset the board: the next boot reports it.
fn expect_watchdog_reset() {
    write(RESET_RECORD + 4, CAUSE_WATCHDOG);
}

/// The parameter store: SSRAM with NOR flash semantics (erase to ones, programming clears
/// bits only), at the board's address.
struct SsramNvm;

impl NvmDevice for SsramNvm {
    fn read(&mut self, offset: usize, buf: &mut [u8]) -> Result<(), NvmError> {
        if offset.checked_add(buf.len()).is_none_or(|end| end > NVM_SIZE) {
            return Err(NvmError::OutOfRange);
        }
        for (i, b) in buf.iter_mut().enumerate() {
            let a = NVM_BASE + offset + i;
            *b = (read(a & !3) >> (8 * (a & 3))) as u8;
        }
        Ok(())
    }
    fn erase(&mut self, page: usize) -> Result<(), NvmError> {
        if (page + 1) * PAGE_SIZE > NVM_SIZE {
            return Err(NvmError::OutOfRange);
        }
        for a in (NVM_BASE + page * PAGE_SIZE..NVM_BASE + (page + 1) * PAGE_SIZE).step_by(4) {
            write(a, u32::MAX);
        }
        Ok(())
    }
    fn program(&mut self, offset: usize, data: &[u8]) -> Result<(), NvmError> {
        if offset % 4 != 0 || data.len() % 4 != 0 || offset + data.len() > NVM_SIZE {
            return Err(NvmError::OutOfRange);
        }
        for (i, w) in data.chunks_exact(4).enumerate() {
            let a = NVM_BASE + offset + 4 * i;
            write(a, read(a) & u32::from_le_bytes([w[0], w[1], w[2], w[3]]));
        }
        Ok(())
    }
}

extern "C" {
    static _stack_start: u32;
    static _stack_end: u32;
}

/// The stack's ends: only the linker symbols' addresses are taken, never their contents.
fn stack_bounds() -> (usize, usize) {
    (core::ptr::addr_of!(_stack_end) as usize, core::ptr::addr_of!(_stack_start) as usize)
}

/// Paints the stack below the current frame (less a margin for this function's own).
fn paint_stack() {
    let (bottom, _) = stack_bounds();
    let sp = cortex_m::register::msp::read() as usize - 64;
    for a in (bottom..sp & !3).step_by(4) {
        write(a, STACK_PAINT);
    }
}

/// The stack's size and the most of it used so far: from its bottom, the first word the
/// paint no longer holds.
fn stack_used() -> (u32, u32) {
    let (bottom, top) = stack_bounds();
    let first = (bottom..top).step_by(4).find(|&a| read(a) != STACK_PAINT).unwrap_or(top);
    ((top - bottom) as u32, (top - first) as u32)
}

/// SysTick counts down from 2^24 - 1 on the core clock; [`Clock::since`] counts its wraps
/// while polled at least once per wrap (0.67 s of virtual time).
struct Clock {
    _syst: SYST,
}

const WRAP: u64 = 1 << 24;

impl Clock {
    fn now(&self) -> u32 {
        SYST::get_current()
    }
    fn elapsed(start: u32, end: u32) -> u64 {
        (start as u64 + WRAP - end as u64) % WRAP
    }
}

static IN_HANDLER: AtomicBool = AtomicBool::new(false);

#[panic_handler]
fn panic(_: &core::panic::PanicInfo) -> ! {
    expect_watchdog_reset();
    if !IN_HANDLER.swap(true, Ordering::SeqCst) {
        safe_state(SafeBy::Panic);
    }
    loop {
        cortex_m::asm::nop();
    }
}

#[allow(unsafe_code)] // cortex-m-rt declares the HardFault handler unsafe
#[exception]
unsafe fn HardFault(_: &ExceptionFrame) -> ! {
    expect_watchdog_reset();
    if !IN_HANDLER.swap(true, Ordering::SeqCst) {
        safe_state(SafeBy::HardFault);
    }
    loop {
        cortex_m::asm::nop();
    }
}

/// The watchdog's first expiry (its interrupt is the NMI on the AN386): the outputs safe,
/// the reset recorded; its second expiry resets the board.
#[allow(unsafe_code)] // cortex-m-rt declares the NMI handler unsafe
#[exception]
unsafe fn NonMaskableInt() {
    expect_watchdog_reset();
    safe_state(SafeBy::Watchdog);
    loop {
        cortex_m::asm::nop();
    }
}

#[inline(never)]
fn hang() -> ! {
    // A control loop that never returns, as a bug would leave it.
    loop {
        core::hint::spin_loop();
    }
}

/// `n` runs of a budget workload on a fresh bench, their SysTick counts less the measuring
/// loop's own. The bench (a node and a hand of its own) is on the stack, in this frame only:
/// the service's stack figure is read before any workload runs (`myohand_sim::pil`).
#[inline(never)]
fn workload(clock: &Clock, w: myohand_device::budget::Workload, n: u32) -> u64 {
    let mut bench = Bench::new();
    let mut total = 0u64;
    let mut overhead = 0u64;
    for _ in 0..n {
        let t0 = clock.now();
        bench.run(w);
        let t1 = clock.now();
        total += Clock::elapsed(t0, t1);
        let t2 = clock.now();
        let t3 = clock.now();
        overhead += Clock::elapsed(t2, t3);
        watchdog_feed();
    }
    core::hint::black_box(bench.sink);
    total.saturating_sub(overhead)
}

/// The node and the hand application, in static RAM (the STM32 image keeps them in main's
/// frame), built in a frame of their own that is gone once they are.
#[inline(never)]
fn build() -> (&'static mut Node<SsramNvm>, &'static mut Hand) {
    let node = cortex_m::singleton!(NODE: Node<SsramNvm> = Node::new(NODE_ID, SsramNvm, 0)).expect("once");
    let hand = cortex_m::singleton!(HAND: Hand = Hand::new(node)).expect("once");
    (node, hand)
}

#[entry]
fn main() -> ! {
    paint_stack();
    let cp = cortex_m::Peripherals::take().expect("core peripherals");
    uart_init();
    watchdog_init();
    let mut syst = cp.SYST;
    syst.set_clock_source(SystClkSource::Core);
    syst.set_reload((WRAP - 1) as u32);
    syst.clear_current();
    syst.enable_counter();
    let clock = Clock { _syst: syst };

    let (cause, watchdog_resets) = boot_cause();
    // The node and the hand application in static RAM, as the STM32 image keeps them in
    // main's frame: built in place, so that the stack holds the services' frames only.
    let (node, hand) = build();
    // The boot's own peak (the node's construction, in temporaries), then the stack painted
    // again for the service's.
    let (_, boot_stack_used_bytes) = stack_used();
    paint_stack();
    let mut target = Target::boot(node, hand, cause, &mut |a| send(&a));
    let mut lines = Lines::default();
    // The answers to one request, kept until its measurement ends: the node's transmit
    // queue (48) and a terminal line, with room to spare.
    let queue = cortex_m::singleton!(QUEUE: heapless::Vec<Answer, 52> = heapless::Vec::new()).expect("once");
    let (mut requests, mut max_counts) = (0u32, 0u32);
    let mut healthy = true;
    loop {
        let b = next_byte(healthy);
        let Some(line) = lines.push(b) else { continue };
        // Each request starts with the watchdog's whole budget (the wait fed it, or not).
        if healthy {
            watchdog_feed();
        }
        let t0 = clock.now();
        // The answers are sent after the measurement; at most the node's queue of frames.
        let answers = &mut *queue;
        answers.clear();
        // Past the capacity (never: the node's queue is smaller), an answer is sent at once.
        let mut keep = |a: Answer| {
            if let Err(a) = answers.push(a) {
                send(&a);
            }
        };
        let action = target.serve(line, &mut keep);
        let counts = Clock::elapsed(t0, clock.now()) as u32;
        requests = requests.saturating_add(1);
        max_counts = max_counts.max(counts);
        match action {
            Action::Feed => {
                watchdog_feed();
                healthy = true;
            }
            Action::Unsafe => healthy = false,
            Action::None => {}
            Action::Figures => {
                let (stack_bytes, stack_used_bytes) = stack_used();
                keep(Answer::Figures(Figures {
                    clock_hz: CLOCK_HZ,
                    requests,
                    max_request_counts: max_counts,
                    refused: target.refused,
                    stack_bytes,
                    boot_stack_used_bytes,
                    stack_used_bytes,
                    watchdog_resets,
                }));
            }
            Action::Workload(w, n) => {
                let counts = workload(&clock, w, n);
                keep(Answer::Workload { workload: w, runs: n, counts });
            }
            Action::Inject(Inject::Hang) => hang(),
            Action::Inject(Inject::Panic) => panic!("injected"),
            Action::Inject(Inject::HardFault) => cortex_m::asm::udf(),
        }
        answers.iter().for_each(send);
    }
}
