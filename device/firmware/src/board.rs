//! The board's plan, independent of the HAL: ids, timing, where things are.
#![allow(dead_code)]

/// The hand's node id (LSS can change it; the stored id wins).
pub const NODE_ID: u8 = 16;
/// Control period.
pub const TICK_US: u64 = 1000;
/// Parameter storage: flash offset of the first of 8 pages of 2 KiB (see memory.x).
pub const NVM_OFFSET: u32 = 0x1C000;
/// Flash page size of the STM32G431.
pub const PAGE: usize = 2048;
/// FDCAN1's kernel clock (the 24 MHz HSE): the bit timings are derived from it.
pub const CAN_CLOCK_HZ: u32 = 24_000_000;
/// PWM frequency of the H-bridge.
pub const PWM_HZ: u32 = 20_000;

/// 12-bit ADC readings to the 10-bit counts the calibration entries (0x2600) are in.
pub const fn to_10_bit(sample_12: u16) -> u16 {
    sample_12 >> 2
}
