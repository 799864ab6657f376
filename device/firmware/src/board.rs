//! The board's plan, independent of the HAL: ids, timing, where things are, and the safe
//! state of the motor bridge as register writes that need no driver (the crash handlers).
#![allow(dead_code)]

/// The hand's node id (LSS can change it; the stored id wins).
pub const NODE_ID: u8 = 16;
/// Control period.
pub const TICK_US: u64 = 1000;
/// Parameter storage: flash offset of the first of the 14 pages of 2 KiB (see memory.x).
pub const NVM_OFFSET: u32 = 0x19000;
const _: () = assert!(NVM_OFFSET as usize + myohand_device::storage::NVM_SIZE == 128 * 1024, "the last pages");
/// Flash page size of the STM32G431.
pub const PAGE: usize = 2048;
/// FDCAN1's kernel clock (the 24 MHz HSE): the bit timings are derived from it.
pub const CAN_CLOCK_HZ: u32 = 24_000_000;
/// PWM frequency of the H-bridge.
pub const PWM_HZ: u32 = 20_000;
/// The independent watchdog's timeout (ms). Longer than a flash page erase, which stalls
/// the single-bank G431 (22 ms typical, 40 ms at most; RM0440 and the datasheet), and which
/// storage only starts with the motor idle; short enough that a hung loop leaves the motor
/// driven for at most this long.
pub const WATCHDOG_MS: u32 = 50;
const _: () = assert!(WATCHDOG_MS > 40 && WATCHDOG_MS as u64 * 1000 >= 20 * TICK_US, "outlast an erase and 20 ticks");

/// 12-bit ADC readings to the 10-bit counts the calibration entries (0x2600) are in.
pub const fn to_10_bit(sample_12: u16) -> u16 {
    sample_12 >> 2
}

/// The over-current trip's shunt, in the bridge's ground return (mohm): its voltage goes to
/// COMP4's + input (PB0) against DAC3 channel 2, whose output breaks TIM1 (the PWM low, the
/// VNH5019 braking to ground) within the PWM period. 50 mohm: 1 A is 50 mV, a DAC step
/// (3.3 V / 4096) is 16 mA.
pub const TRIP_SHUNT_MOHM: u32 = 50;
/// The DAC's reference (mV) and its full scale (12 bit).
pub const DAC_REF_MV: u32 = 3300;
pub const DAC_FULL: u16 = 4095;

/// The DAC3 code for a trip threshold (mA, `Drive::trip_ma`): the shunt's voltage at that
/// current, rounded down (a trip a step early, never late); none (`Drive::NO_TRIP`) and
/// anything past the DAC's range at its full scale, which the shunt never reaches.
pub const fn trip_dac_code(trip_ma: u16) -> u16 {
    if trip_ma == myohand_device::hand::Drive::NO_TRIP {
        return DAC_FULL;
    }
    let code = trip_ma as u64 * TRIP_SHUNT_MOHM as u64 * DAC_FULL as u64 / (1000 * DAC_REF_MV as u64);
    if code > DAC_FULL as u64 {
        DAC_FULL
    } else {
        code as u16
    }
}

/// One register operation of the safe state.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RegOp {
    /// Write the whole register.
    Write { addr: u32, value: u32 },
    /// Read, clear `mask`, set `bits`, write back.
    Modify { addr: u32, mask: u32, bits: u32 },
}

// RM0440 (STM32G4) register map: GPIOA 0x4800_0000, GPIOB 0x4800_0400 (MODER +0x00,
// BSRR +0x18), TIM1 0x4001_2C00 (CCR1 +0x34).
pub const GPIOA: u32 = 0x4800_0000;
pub const GPIOB: u32 = 0x4800_0400;
pub const TIM1: u32 = 0x4001_2C00;
pub const MODER: u32 = 0x00;
pub const ODR: u32 = 0x14;
pub const BSRR: u32 = 0x18;
pub const CCR1: u32 = 0x34;
/// The bridge's pins: PWM on PA8, INA on PB4, INB on PB5.
pub const PWM_PIN: u32 = 8;
pub const INA_PIN: u32 = 4;
pub const INB_PIN: u32 = 5;

/// The motor bridge's safe state, in this order: the PWM pin driven low as a plain output
/// (whatever the timer does), INA and INB low (the VNH5019 brakes to ground: the motor is
/// shorted and stops, the worm gear holds the grip), the timer's compare at 0. Nothing here
/// needs a clock, a driver or the stack beyond a few words: the panic, HardFault and NMI
/// handlers run it first.
pub const SAFE_STATE: [RegOp; 4] = [
    RegOp::Write { addr: GPIOA + BSRR, value: 1 << (PWM_PIN + 16) },
    RegOp::Modify { addr: GPIOA + MODER, mask: 0b11 << (2 * PWM_PIN), bits: 0b01 << (2 * PWM_PIN) },
    RegOp::Write { addr: GPIOB + BSRR, value: (1 << (INA_PIN + 16)) | (1 << (INB_PIN + 16)) },
    RegOp::Write { addr: TIM1 + CCR1, value: 0 },
];

/// The PWM pin back to its timer (alternate function; its AF6 selection in AFRH is never
/// touched by [`SAFE_STATE`]) once a drive is safe again after the loop put the bridge safe:
/// without it the pin stays a plain low output and the hand could never move again until a
/// reset, its watchdog fed. Applied after the tick's compare value is set, so the pin resumes
/// at the drive it is given.
pub const PWM_RESTORE: [RegOp; 1] =
    [RegOp::Modify { addr: GPIOA + MODER, mask: 0b11 << (2 * PWM_PIN), bits: 0b10 << (2 * PWM_PIN) }];

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    /// The registers as the hardware treats these writes: BSRR sets and resets ODR bits.
    #[derive(Default)]
    struct Regs(HashMap<u32, u32>);

    impl Regs {
        fn apply(&mut self, ops: &[RegOp]) {
            for op in ops {
                match *op {
                    RegOp::Write { addr, value } if addr & 0xFF == BSRR => {
                        let odr = self.0.entry(addr - BSRR + ODR).or_default();
                        *odr = (*odr | (value & 0xFFFF)) & !(value >> 16);
                    }
                    RegOp::Write { addr, value } => {
                        self.0.insert(addr, value);
                    }
                    RegOp::Modify { addr, mask, bits } => {
                        let r = self.0.entry(addr).or_default();
                        *r = (*r & !mask) | bits;
                    }
                }
            }
        }
        fn mode(&self, port: u32, pin: u32) -> u32 {
            (self.0.get(&(port + MODER)).copied().unwrap_or(0) >> (2 * pin)) & 0b11
        }
        fn level(&self, port: u32, pin: u32) -> bool {
            self.0.get(&(port + ODR)).copied().unwrap_or(0) & (1 << pin) != 0
        }
    }

    #[test]
    fn the_safe_state_brakes_the_bridge_from_a_closing_drive() {
        // Closing at 80 %: PA8 in its timer function, INA high, INB low, CCR1 at 800 of 1000.
        let mut r = Regs::default();
        r.0.insert(GPIOA + MODER, 0xABFF_FFFF & !(0b11 << 16) | (0b10 << 16));
        r.0.insert(GPIOA + ODR, 1 << PWM_PIN);
        r.0.insert(GPIOB + ODR, 1 << INA_PIN);
        r.0.insert(TIM1 + CCR1, 800);
        r.apply(&SAFE_STATE);
        assert_eq!(r.mode(GPIOA, PWM_PIN), 0b01, "PA8 a plain output");
        assert!(!r.level(GPIOA, PWM_PIN), "PWM low");
        assert!(!r.level(GPIOB, INA_PIN) && !r.level(GPIOB, INB_PIN), "INA = INB = 0: brake to ground");
        assert_eq!(r.0[&(TIM1 + CCR1)], 0);
        // The other pins of port A keep their modes.
        assert_eq!(r.0[&(GPIOA + MODER)] & !(0b11 << 16), 0xABFF_FFFF & !(0b11 << 16));
    }

    #[test]
    fn after_the_safe_state_the_pwm_pin_returns_to_its_timer_and_nothing_else_moves() {
        const AFRH: u32 = 0x24;
        let mut r = Regs::default();
        let moder = 0xABFF_FFFF & !(0b11 << 16) | (0b10 << 16);
        r.0.insert(GPIOA + MODER, moder);
        r.0.insert(GPIOA + AFRH, 0x6); // PA8: AF6, TIM1_CH1
        r.0.insert(TIM1 + CCR1, 800);
        r.apply(&SAFE_STATE);
        assert_eq!(r.mode(GPIOA, PWM_PIN), 0b01);
        r.0.insert(TIM1 + CCR1, 300); // the next safe tick's duty, set first
        r.apply(&PWM_RESTORE);
        assert_eq!(r.mode(GPIOA, PWM_PIN), 0b10, "PA8 back in its alternate function");
        assert_eq!(r.0[&(GPIOA + MODER)], moder, "every pin's mode as before the safe state");
        assert_eq!(r.0[&(GPIOA + AFRH)], 0x6, "still TIM1_CH1");
        assert_eq!(r.0[&(TIM1 + CCR1)], 300);
    }

    #[test]
    fn the_trip_threshold_is_the_shunts_voltage_in_dac_steps_never_above_it() {
        use myohand_device::hand::Drive;
        // 1 A through 50 mohm is 50 mV: 62.05 steps of 3.3 V / 4095, rounded down.
        assert_eq!(trip_dac_code(1000), 62);
        assert_eq!(trip_dac_code(0), 0);
        for ma in [1u16, 123, 2500, 40_000] {
            let mv = trip_dac_code(ma) as f64 * DAC_REF_MV as f64 / DAC_FULL as f64;
            let shunt_mv = ma as f64 * TRIP_SHUNT_MOHM as f64 / 1000.0;
            assert!(mv <= shunt_mv && shunt_mv - mv < 0.81, "{ma} mA: {mv} mV against {shunt_mv} mV");
        }
        // No trip: the full scale, which the shunt never reaches (66 A).
        assert_eq!(trip_dac_code(Drive::NO_TRIP), DAC_FULL);
    }

    #[test]
    fn the_pwm_pin_is_low_before_it_becomes_an_output() {
        // Switching the mode first would drive the pin at the level its ODR held.
        let low = SAFE_STATE.iter().position(|op| *op == RegOp::Write { addr: GPIOA + BSRR, value: 1 << 24 });
        let output =
            SAFE_STATE.iter().position(|op| matches!(op, RegOp::Modify { addr, .. } if *addr == GPIOA + MODER));
        assert!(low.unwrap() < output.unwrap());
    }
}
