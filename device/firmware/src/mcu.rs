//! The hardware shell: drivers of `stm32g4xx-hal` feeding the sans-I/O firmware.

use core::num::{NonZeroU16, NonZeroU8};
use core::sync::atomic::{AtomicBool, AtomicU32, Ordering};

use cortex_m::peripheral::syst::SystClkSource;
use cortex_m_rt::{entry, exception, ExceptionFrame};
use embedded_storage::nor_flash::{ErrorType, NorFlash, NorFlashError, NorFlashErrorKind, ReadNorFlash};
use fdcan::config::NominalBitTiming;
use fdcan::filter::{StandardFilter, StandardFilterSlot};
use fdcan::frame::{FrameFormat, TxFrameHeader};
use fdcan::id::{Id, StandardId};
use hal::adc::config::{AdcConfig, SampleTime};
use hal::adc::{AdcClaim, AdcCommonExt};
use hal::can::CanExt;
use hal::comparator::{self, ComparatorExt, ComparatorSplit};
use hal::dac::{Dac3IntSig2, DacExt, DacOut};
use hal::flash::{FlashExt, FlashSize, FlashWriter, Parts};
use hal::gpio::GpioExt;
use hal::independent_watchdog::IndependentWatchdog;
use hal::prelude::*;
use hal::pwr::PwrExt;
use hal::rcc::{Config, RccExt};
use hal::stasis::Freeze;
use hal::stm32::Peripherals;
use hal::time::RateExtU32;
use myohand_device::bit_timing::{BitTiming, FDCAN};
use myohand_device::flash::FlashNvm;
use myohand_device::hand::{Hand, HandHooks, ResetCause, Sensors};
use myohand_device::{CanFrame, Event, Node};
use stm32g4xx_hal as hal;

use crate::board::{self, RegOp};

/// Puts the motor bridge in its safe state (board::SAFE_STATE) with plain register writes:
/// no driver, no clock, no allocation, callable from any handler.
fn safe_state() {
    apply(&board::SAFE_STATE);
}

/// Applies register operations of board.rs (host-tested there).
#[allow(unsafe_code)] // volatile writes to the GPIO and timer registers the RM0440 documents
fn apply(ops: &[RegOp]) {
    for &op in ops {
        // SAFETY: the addresses are GPIOA/GPIOB/TIM1 registers of this MCU (board.rs,
        // host-tested); a stray write there can only stop the motor.
        unsafe {
            match op {
                RegOp::Write { addr, value } => core::ptr::write_volatile(addr as *mut u32, value),
                RegOp::Modify { addr, mask, bits } => {
                    let r = core::ptr::read_volatile(addr as *const u32);
                    core::ptr::write_volatile(addr as *mut u32, (r & !mask) | bits);
                }
            }
        }
    }
}

/// TIM1's break from COMP4 (the over-current trip): enabled, active high, outputs to their
/// idle level when it fires, no automatic re-enable.
#[allow(unsafe_code)] // TIM1's AF1 and BDTR, which the HAL's PWM driver does not configure
fn trip_arm() {
    // SAFETY: TIM1 is owned by the PWM driver, which never writes AF1 or BDTR's break bits;
    // this runs once, before the loop drives the bridge.
    let tim1 = unsafe { &*hal::stm32::TIM1::ptr() };
    tim1.af1().modify(|_, w| w.bkcmp4e().set_bit());
    tim1.cr2().modify(|_, w| w.ois1().clear_bit());
    tim1.bdtr().modify(|_, w| w.bke().set_bit().bkp().set_bit().ossi().set_bit().aoe().clear_bit());
    tim1.sr().modify(|_, w| w.bif().clear_bit());
    tim1.bdtr().modify(|_, w| w.moe().set_bit());
}

/// The trip fired since it was last re-armed (TIM1's break flag).
#[allow(unsafe_code)] // a read of TIM1's status register
fn trip_fired() -> bool {
    // SAFETY: a read of a status register.
    let tim1 = unsafe { &*hal::stm32::TIM1::ptr() };
    tim1.sr().read().bif().bit_is_set()
}

/// With the drive off: the break flag cleared and the outputs enabled again (a break still
/// active keeps them off).
#[allow(unsafe_code)] // TIM1's SR and BDTR.MOE
fn trip_rearm() {
    // SAFETY: as trip_arm; the drive is off, so enabling the outputs drives nothing.
    let tim1 = unsafe { &*hal::stm32::TIM1::ptr() };
    if tim1.sr().read().bif().bit_is_set() {
        tim1.sr().modify(|_, w| w.bif().clear_bit());
        tim1.bdtr().modify(|_, w| w.moe().set_bit());
    }
}

/// A panic: the bridge safe first, then wait for the watchdog, which restarts the hand and
/// has it report the restart (EMCY 0x6010, 0x1003, 0x2700:10).
#[panic_handler]
fn panic(_: &core::panic::PanicInfo) -> ! {
    safe_state();
    loop {
        cortex_m::asm::nop();
    }
}

#[allow(unsafe_code)] // cortex-m-rt declares the HardFault handler unsafe
#[exception]
unsafe fn HardFault(_: &ExceptionFrame) -> ! {
    safe_state();
    loop {
        cortex_m::asm::nop();
    }
}

/// SysTick's wraps, one a control tick, counted by its exception: none is lost while the loop
/// is busy (a page erase), and the loop's [`myohand_device::clock::TickClock`] takes them all.
static TICKS: AtomicU32 = AtomicU32::new(0);

#[exception]
fn SysTick() {
    TICKS.fetch_add(1, Ordering::Relaxed);
}

/// A flash read met a double ECC error (a double word a power cut tore): the storage skips it.
static ECC_FAULT: AtomicBool = AtomicBool::new(false);

/// FLASH_ECCR (RM0440): ECCD, the double error that raised the NMI; written 1 to clear.
const FLASH_ECCR: u32 = 0x4002_2018;
const ECCD: u32 = 1 << 31;

#[allow(unsafe_code)] // cortex-m-rt declares the NMI handler unsafe; FLASH_ECCR read and clear
#[exception]
unsafe fn NonMaskableInt() {
    // SAFETY: FLASH_ECCR is this MCU's flash ECC register; writing ECCD clears the flag.
    let eccr = core::ptr::read_volatile(FLASH_ECCR as *const u32);
    if eccr & ECCD != 0 {
        // A torn record in the parameter pages: flag it for the reader and carry on.
        core::ptr::write_volatile(FLASH_ECCR as *mut u32, eccr | ECCD);
        ECC_FAULT.store(true, Ordering::SeqCst);
        return;
    }
    // The clock security system or an SRAM parity error: nothing the loop can trust.
    safe_state();
    loop {
        cortex_m::asm::nop();
    }
}

/// The FDCAN nominal timing for `kbit` from the board's clock; 1 Mbit/s if the clock cannot
/// give that rate exactly (the node refuses to configure such a rate in the first place only
/// when its table lacks it).
fn nominal_timing(kbit: u16) -> NominalBitTiming {
    let t = BitTiming::for_rate(board::CAN_CLOCK_HZ, kbit, FDCAN)
        .or_else(|| BitTiming::for_rate(board::CAN_CLOCK_HZ, 1000, FDCAN))
        .expect("1 Mbit/s from 24 MHz");
    NominalBitTiming {
        prescaler: NonZeroU16::new(t.prescaler).expect("nonzero"),
        seg1: NonZeroU8::new(t.seg1 as u8).expect("nonzero"),
        seg2: NonZeroU8::new(t.seg2).expect("nonzero"),
        sync_jump_width: NonZeroU8::new(t.sjw).expect("nonzero"),
    }
}

/// The HAL's flash writer as `embedded-storage` NOR flash, over the NVM pages.
struct Flash {
    w: FlashWriter<'static, { board::PAGE as u32 }>,
}

#[derive(Debug)]
struct FlashError;
impl NorFlashError for FlashError {
    fn kind(&self) -> NorFlashErrorKind {
        NorFlashErrorKind::Other
    }
}
impl ErrorType for Flash {
    type Error = FlashError;
}
impl ReadNorFlash for Flash {
    const READ_SIZE: usize = 1;
    fn read(&mut self, offset: u32, bytes: &mut [u8]) -> Result<(), FlashError> {
        ECC_FAULT.store(false, Ordering::SeqCst);
        let data = self.w.read(board::NVM_OFFSET + offset, bytes.len()).map_err(|_| FlashError)?;
        bytes.copy_from_slice(data);
        // A torn double word fails its ECC: the NMI handler took the flag down (below).
        if ECC_FAULT.load(Ordering::SeqCst) {
            return Err(FlashError);
        }
        Ok(())
    }
    fn capacity(&self) -> usize {
        myohand_device::storage::NVM_SIZE
    }
}
impl NorFlash for Flash {
    const WRITE_SIZE: usize = 8;
    const ERASE_SIZE: usize = board::PAGE;
    fn erase(&mut self, from: u32, _to: u32) -> Result<(), FlashError> {
        self.w.page_erase(board::NVM_OFFSET + from).map_err(|_| FlashError)
    }
    fn write(&mut self, offset: u32, bytes: &[u8]) -> Result<(), FlashError> {
        self.w.write(board::NVM_OFFSET + offset, bytes, true).map_err(|_| FlashError)
    }
}

fn to_frame(id: Id, data: &[u8]) -> Option<CanFrame> {
    match id {
        Id::Standard(s) => CanFrame::new(s.as_raw(), data),
        Id::Extended(_) => None,
    }
}

#[entry]
fn main() -> ! {
    let dp = Peripherals::take().expect("peripherals");
    let cp = cortex_m::Peripherals::take().expect("core peripherals");
    let pwr = dp.PWR.constrain().freeze();
    let mut rcc = dp.RCC.constrain().freeze(Config::hse(24.MHz()), pwr);
    let reason = rcc.get_reset_reason();
    let cause = if reason.independent_watchdog || reason.window_watchdog {
        ResetCause::Watchdog
    } else if reason.software {
        ResetCause::Software
    } else if reason.brown_out {
        ResetCause::BrownOut
    } else if reason.reset_pin {
        ResetCause::ResetPin
    } else {
        ResetCause::PowerOn
    };
    rcc.clear_reset_reason();

    // Storage on the last flash pages.
    let parts: &'static mut Parts = cortex_m::singleton!(: Parts = dp.FLASH.constrain()).expect("flash once");
    let nvm =
        FlashNvm::new(Flash { w: parts.writer(FlashSize::Sz128K) }, 0).expect("the store's pages are the flash's");

    // The node and the application.
    let mut node = Node::new(board::NODE_ID, nvm, 0);
    let mut hand = Hand::new(&node);
    let mut hooks = HandHooks;
    hand.report_boot(cause, &mut node);

    // FDCAN1, classic CAN, at the stored LSS bit rate (1 Mbit/s by default: 24 quanta of the
    // 24 MHz kernel clock, sample point 87.5 %).
    let gpioa = dp.GPIOA.split(&mut rcc);
    let gpiob = dp.GPIOB.split(&mut rcc);
    let mut can = {
        let rx = gpioa.pa11.into_alternate();
        let tx = gpioa.pa12.into_alternate();
        let mut can = dp.FDCAN1.fdcan(tx, rx, &mut rcc);
        can.set_protocol_exception_handling(false);
        can.set_nominal_bit_timing(nominal_timing(node.bit_rate_kbit()));
        can.set_standard_filter(StandardFilterSlot::_0, StandardFilter::accept_all_into_fifo0());
        can.into_normal()
    };

    // Sensors: ADC1 (current PA0, battery PA1, finger PA2, thumb PA3), ADC2 (temperature PA6,
    // EMG close PA7); EMG open on ADC1 PB1.
    let mut delay = cortex_m::delay::Delay::new(cp.SYST, rcc.clocks.ahb_clk.raw());
    let common = dp.ADC12_COMMON.claim(Default::default(), &mut rcc);
    let mut adc1 = common.claim_and_configure(dp.ADC1, AdcConfig::default(), &mut delay);
    let mut adc2 = common.claim_and_configure(dp.ADC2, AdcConfig::default(), &mut delay);
    let (pa0, pa1, pa2, pa3) =
        (gpioa.pa0.into_analog(), gpioa.pa1.into_analog(), gpioa.pa2.into_analog(), gpioa.pa3.into_analog());
    let (pa6, pa7, pb1) = (gpioa.pa6.into_analog(), gpioa.pa7.into_analog(), gpiob.pb1.into_analog());
    // The over-current trip, a chain apart from the current reading: the shunt (PB0) into
    // COMP4 against DAC3 channel 2 (internal), set every tick to the hand's threshold.
    // (The HAL's note: its DAC works only once the buffer is calibrated, even internally.)
    let trip_dac = dp.DAC3.constrain(Dac3IntSig2, &mut rcc).calibrate_buffer(&mut delay).enable(&mut rcc);
    let (mut trip_dac, [trip_level]) = trip_dac.freeze();
    trip_dac.set_value(board::DAC_FULL);
    let (_, _, _, comp4) = dp.COMP.split(&mut rcc);
    let _trip =
        comp4.comparator(gpiob.pb0.into_analog(), trip_level, comparator::Config::default(), &rcc.clocks).enable();
    let mut syst = delay.free();

    // H-bridge: PWM on TIM1 CH1 (PA8), direction INA PB4, INB PB5 (both low: brake).
    let mut pwm = dp.TIM1.pwm(gpioa.pa8.into_alternate(), board::PWM_HZ.Hz(), &mut rcc);
    pwm.enable();
    // COMP4 into TIM1's break (AF1.BKCMP4E), active high: the outputs off at once, to their
    // idle level (OSSI, OIS1 = 0: the PWM low, the VNH5019 braking to ground), latched
    // (AOE = 0) until the loop re-arms it with the drive off (RM0440 28.3.19).
    trip_arm();
    let mut ina = gpiob.pb4.into_push_pull_output();
    let mut inb = gpiob.pb5.into_push_pull_output();

    // The independent watchdog (its own LSI clock): fed by the control loop only, and only
    // when the tick's drive passed the hand's own check.
    let mut watchdog = IndependentWatchdog::new(dp.IWDG);
    watchdog.start(hal::time::MicroSecond::from_ticks(board::WATCHDOG_MS * 1000));

    // SysTick: one wrap per control tick.
    let sysclk = rcc.clocks.sys_clk.raw();
    syst.set_clock_source(SystClkSource::Core);
    syst.set_reload(sysclk / 1000 - 1);
    syst.clear_current();
    syst.enable_interrupt();
    syst.enable_counter();

    let mut clock = myohand_device::clock::TickClock::new(TICKS.load(Ordering::Relaxed), board::TICK_US);
    let mut now_us: u64 = 0;
    // The bridge was put safe by the loop (its PWM pin a plain output): restored at the next
    // safe drive.
    let mut parked = false;
    let mut buf = [0u8; 8];
    // An LSS bit-rate switch in progress (CiA 305): silent from the activation, the new rate
    // after one switch delay, transmitting again after a second one.
    // (switch at, resume at, kbit, switched)
    let mut switch: Option<(u64, u64, u16, bool)> = None;
    loop {
        // Frames in: every one waiting, as soon as it arrives.
        while let Ok(rx) = can.receive0(&mut buf) {
            let info = rx.unwrap();
            if !info.rtr {
                if let Some(f) = to_frame(info.id, &buf[..info.len as usize]) {
                    node.handle_frame(now_us, &f, &mut hooks);
                }
            }
        }
        let (ticks, now) = clock.read(TICKS.load(Ordering::Relaxed));
        if ticks > 0 {
            // Every tick counted, a late loop's too: the services see the time it is.
            now_us = now;
            node.handle_timeout(now_us);
            while let Some(e) = node.poll_event() {
                if let Event::ActivateBitRate { kbit, delay_ms } = e {
                    let delay_us = delay_ms as u64 * 1000;
                    switch = Some((now_us + delay_us, now_us + 2 * delay_us, kbit, false));
                }
                hand.on_event(now_us, &e, &mut node);
            }
            if let Some((at, resume, kbit, switched)) = switch {
                if !switched && now_us >= at {
                    let mut config = can.into_config_mode();
                    config.set_nominal_bit_timing(nominal_timing(kbit));
                    can = config.into_normal();
                    switch = Some((at, resume, kbit, true));
                }
                if now_us >= resume {
                    switch = None;
                }
            }
            let s = Sensors {
                current_counts: board::to_10_bit(adc1.convert(&pa0, SampleTime::Cycles_24_5)),
                battery_counts: board::to_10_bit(adc1.convert(&pa1, SampleTime::Cycles_24_5)),
                finger_counts: board::to_10_bit(adc1.convert(&pa2, SampleTime::Cycles_24_5)),
                thumb_counts: board::to_10_bit(adc1.convert(&pa3, SampleTime::Cycles_24_5)),
                temperature_counts: board::to_10_bit(adc2.convert(&pa6, SampleTime::Cycles_24_5)),
                emg_close: board::to_10_bit(adc2.convert(&pa7, SampleTime::Cycles_24_5)),
                emg_open: board::to_10_bit(adc1.convert(&pb1, SampleTime::Cycles_24_5)),
                tripped: trip_fired(),
            };
            let d = hand.tick(now_us, &s, &mut node);
            if !hand.drive_is_safe(&d) {
                // The drive breaks a rule a fault set: the bridge safe, and no feeding, so
                // the watchdog restarts the hand unless the next tick is right again.
                safe_state();
                parked = true;
                continue;
            }
            watchdog.feed();
            trip_dac.set_value(board::trip_dac_code(d.trip_ma));
            if d.duty_permille <= 0 {
                trip_rearm();
            }
            let magnitude = d.duty_permille.unsigned_abs().min(1000) as u32;
            let _ = pwm.set_duty_cycle_fraction(magnitude as u16, 1000);
            if parked {
                // Safe again: the PWM pin back to its timer, at the duty just set.
                apply(&board::PWM_RESTORE);
                parked = false;
            }
            match (d.duty_permille.signum(), d.brake) {
                (1, _) => {
                    ina.set_high();
                    inb.set_low();
                }
                (-1, _) => {
                    ina.set_low();
                    inb.set_high();
                }
                _ => {
                    // Brake: both low shorts the motor to ground through the low sides.
                    ina.set_low();
                    inb.set_low();
                }
            }
        }
        // Frames out, while the controller has room. None while the bit rate switches: what
        // the node queues meanwhile is stale by the time the bus runs at the new rate.
        if switch.is_some() {
            while node.poll_transmit().is_some() {}
        }
        while let Some(f) = node.poll_transmit() {
            let header = TxFrameHeader {
                len: f.len() as u8,
                id: StandardId::new(f.id()).expect("11-bit id").into(),
                frame_format: FrameFormat::Standard,
                bit_rate_switching: false,
                marker: None,
            };
            if can.transmit(header, f.data()).is_err() {
                break; // mailboxes full: the rest waits for the next loop
            }
        }
    }
}
