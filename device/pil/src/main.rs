//! The myohand firmware's processor-in-the-loop image: the same node and hand application as
//! `myohand-firmware`, on an emulated Cortex-M4F (QEMU's `mps2-an386`), with a board layer
//! that carries the hand's CAN frames, its sensor readings and its motor drive over UART0 to
//! a host that runs the plant, in lock-step (`myohand_device::pil`, the link's lines;
//! `myohand_sim::pil`, the host's side).
//!
//! - UART0 (CMSDK APB UART at 0x4000_4000): the link, polled.
//! - SysTick on the core clock: the measurement of each request and of the budget workloads
//!   (QEMU's `-icount shift=0`: one instruction per virtual ns, so a count of the 25 MHz
//!   clock is 40 instructions).
//! - The FPU: the hand application's single-precision arithmetic (thumbv7em-none-eabihf).
//! - The CMSDK APB watchdog (0x4000_8000): fed by the control ticks whose drive passed the
//!   hand's check; its early warning (NMI) puts the outputs in their safe state, its second
//!   expiry resets the board, and the hand reports the restart (EMCY 0x6010).
//! - The panic and HardFault handlers put the outputs in their safe state (a braked, zero
//!   drive on the link) and wait for the watchdog, as the STM32 image does.
//! - The parameter store: 28 KiB of the board's SSRAM with NOR flash semantics, kept across
//!   a watchdog reset as flash is (erased at power-on).
//!
//! Build: `cargo build --release --target thumbv7em-none-eabihf -p myohand-pil`; run:
//! `qemu-system-arm -M mps2-an386 -icount shift=0 -display none -monitor none -serial stdio
//! -kernel target/thumbv7em-none-eabihf/release/myohand-pil` (what `myohand_sim::pil` does).
#![cfg_attr(target_arch = "arm", no_std, no_main)]
#![deny(unsafe_code)]

mod board;

#[cfg(target_arch = "arm")]
mod mcu;

#[cfg(not(target_arch = "arm"))]
fn main() {
    println!(
        "myohand-pil runs on an emulated Cortex-M4F; build it with --target thumbv7em-none-eabihf \
         and run it with myohand-sim --pil (node id {}, the parameter store at {:#010X})",
        board::NODE_ID,
        board::NVM_BASE
    );
}
