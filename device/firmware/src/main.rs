//! The myohand firmware for an STM32G431 (NUCLEO-G431RB class): the sans-I/O node and hand
//! application of `myohand-device` behind the board's drivers, from `stm32g4xx-hal`:
//! FDCAN1 in classic CAN mode at 1 Mbit/s (PA11 RX, PA12 TX), ADC1/ADC2 for the sensors,
//! TIM1 CH1 PWM at 20 kHz (PA8) with two direction pins (PB4 INA, PB5 INB) for a
//! VNH5019-style H-bridge, SysTick for the 1 kHz control tick, and the last flash pages for
//! parameter storage. The independent watchdog restarts a hung loop; the panic, HardFault
//! and NMI handlers put the bridge in its safe state first (board::SAFE_STATE).
//!
//! Build: `cargo build --release --target thumbv7em-none-eabihf --bin myohand-firmware`;
//! `tools/firmware-size` prints the flash and RAM it takes.
#![cfg_attr(target_arch = "arm", no_std, no_main)]
#![deny(unsafe_code)]

mod board;

#[cfg(target_arch = "arm")]
mod mcu;

#[cfg(not(target_arch = "arm"))]
fn main() {
    // A host build of the workspace compiles the portable plan only; the image is for the MCU.
    println!(
        "myohand-firmware runs on the STM32G431; build it with --target thumbv7em-none-eabihf \
         (node id {}, control period {} us, NVM at flash offset 0x{:05X})",
        board::NODE_ID,
        board::TICK_US,
        board::NVM_OFFSET
    );
}
