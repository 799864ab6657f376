//! Processor-in-the-loop: the firmware on QEMU's emulated Cortex-M4F (mps2-an386) drives
//! the simulated plant in lock-step (`myohand_sim::pil`). The scenarios' summaries agree
//! with the in-process runs, the force limit holds on the plant's true force, and the crash
//! handlers and the watchdog put the hand in its safe state on the target itself.
//!
//! Needs `qemu-system-arm` and the PIL image (tools/setup --tests; tools/test-all builds it).

use myohand_device::hand::ResetCause;
use myohand_device::pil::{Answer, Inject, SafeBy};
use myohand_sim::pil::{default_image, PilHand};
use myohand_sim::plant::PlantParams;
use myohand_sim::scenario::{run_in_process, run_on, Scenario, Summary};

fn root() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_path_buf()
}

fn target(params: PlantParams) -> PilHand {
    PilHand::start(&default_image(), params, 1).unwrap_or_else(|e| panic!("{e}"))
}

fn on_target(s: &Scenario) -> Summary {
    let hand = target(s.plant_params());
    run_on(s, hand, false).0
}

/// The summaries agree within the real-time tolerances (1 mm, 1.5 N, the same states,
/// faults and cycles), the true peaks within 2 %: the target computes in single precision
/// as the host build of the same code does, so they are in fact equal unless the
/// compilers' floating point differs.
fn assert_agree(name: &str, host: &Summary, pil: &Summary) {
    assert!(host.agrees(pil), "{name}: in process {host:?}\non the target {pil:?}");
    let (a, b) = (host.observed.peak_true_force_n, pil.observed.peak_true_force_n);
    assert!((a - b).abs() <= 0.02 * a.max(1.0), "{name}: true peaks {a:.3} N and {b:.3} N");
    assert_eq!(host.observed.emcy, pil.observed.emcy, "{name}: the same EMCYs");
}

#[test]
fn the_grip_scenario_runs_on_the_target_as_in_process_within_the_force_limit() {
    let s = Scenario::parse(&std::fs::read_to_string(root().join("tests/scenarios/grip_ball.toml")).unwrap()).unwrap();
    let host = run_in_process(&s);
    let pil = on_target(&s);
    assert_agree("grip_ball", &host, &pil);
    assert_eq!((pil.state, pil.grip_mode, pil.faults, pil.grip_cycles), (3, 2, 0, 1), "{pil:?}");
    let o = &pil.observed;
    assert!(o.peak_true_force_n > 10.0, "a real grip: {o:?}");
    assert!(o.peak_true_force_n <= 1.10 * o.max_force_setting_n, "{o:?}");
    eprintln!("grip_ball: in process {host:?}\n  on the target {pil:?}");
}

/// Every scenario file (the grip, and the force-limit counterexamples kept as regressions),
/// on two emulators at once: the same summary as in process, the true peak within 1.10 x
/// the tuned maximum where there was a grip.
#[test]
fn every_scenario_agrees_in_process_and_on_the_target() {
    let mut files: Vec<_> = ["tests/scenarios", "tests/scenarios/regressions"]
        .iter()
        .flat_map(|d| std::fs::read_dir(root().join(d)).unwrap())
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    files.sort();
    assert!(files.len() >= 20, "the scenario files: {files:?}");
    let halves: Vec<Vec<_>> = files.chunks(files.len().div_ceil(2)).map(|c| c.to_vec()).collect();
    let runs: Vec<_> = std::thread::scope(|sc| {
        let workers: Vec<_> = halves
            .into_iter()
            .map(|files| {
                sc.spawn(move || {
                    files
                        .into_iter()
                        .map(|path| {
                            let s = Scenario::parse(&std::fs::read_to_string(&path).unwrap()).unwrap();
                            let host = run_in_process(&s);
                            let pil = on_target(&s);
                            (path, host, pil)
                        })
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        workers.into_iter().flat_map(|w| w.join().unwrap()).collect()
    });
    for (path, host, pil) in &runs {
        let name = path.file_stem().unwrap().to_string_lossy();
        assert_agree(&name, host, pil);
        let o = &pil.observed;
        assert!(o.peak_true_force_n <= 1.10 * o.max_force_setting_n, "{name}: {o:?}");
    }
}

use myohand_device::CanFrame;
use myohand_sim::sim::Device;

/// The hand started (NMT) and closing on nothing for 300 ms, its drive read each tick.
fn closing(hand: &mut PilHand, from_ms: u64, ms: u64) -> Vec<i16> {
    let close = myohand_od::pdo::GripCommand::new(myohand_od::table::command::CLOSE);
    let mut duties = vec![];
    for t in from_ms..from_ms + ms {
        if t == from_ms {
            hand.handle_frame(t * 1000, &CanFrame::full_len(0, [0x01, 16]));
        }
        if t % 50 == 0 {
            hand.handle_frame(t * 1000, &CanFrame::new(myohand_od::pdo::rpdo1_cob_id(16), &close.encode()).unwrap());
            hand.handle_frame(t * 1000, &CanFrame::full_len(0x701, [0x05]));
        }
        hand.handle_timeout(t * 1000);
        duties.push(hand.drive.duty_permille);
    }
    duties
}

fn emcy_codes(hand: &mut PilHand) -> Vec<u16> {
    let mut codes = vec![];
    while let Some(f) = hand.poll_transmit() {
        if f.id() == 0x80 + 16 && f.len() == 8 {
            codes.push(u16::from_le_bytes([f.data()[0], f.data()[1]]));
        }
    }
    codes
}

/// An expedited SDO read of the hand's, through the target.
fn sdo_read(hand: &mut PilHand, now_us: u64, index: u16, sub: u8) -> u32 {
    use myohand_wire::sdo::{Address, SdoRequest, SdoResponse};
    while hand.poll_transmit().is_some() {}
    let req = SdoRequest::InitiateUpload { at: Address::new(index, sub) };
    hand.handle_frame(now_us, &CanFrame::full(0x600 + 16, req.encode()));
    let answer = std::iter::from_fn(|| hand.poll_transmit()).find(|f| f.id() == 0x580 + 16).expect("an SDO answer");
    match SdoResponse::decode(answer.data()) {
        Ok(SdoResponse::UploadExpedited { data, .. }) => u32::from_le_bytes(*data.bytes()),
        other => panic!("no value for {index:04X}:{sub}: {other:?}"),
    }
}

/// A hung control loop: the watchdog's early warning puts the outputs in their safe state,
/// its second expiry resets the target, and the hand comes back holding, reports the reset
/// (EMCY 0x6010) and counts it (0x2700:10, kept across the reset as flash keeps it).
#[test]
fn a_hung_loop_is_reset_by_the_watchdog_and_the_hand_comes_back_safe() {
    let mut hand = target(PlantParams::default());
    let before = closing(&mut hand, 0, 300);
    assert!(before.iter().any(|&d| d > 100), "closing before the hang: {before:?}");
    let aperture = hand.plant.aperture_mm();
    hand.crash(Inject::Hang).unwrap();
    assert_eq!(hand.boots, vec![ResetCause::PowerOn, ResetCause::Watchdog]);
    assert_eq!(hand.safe_states.iter().map(|s| s.1).collect::<Vec<_>>(), vec![SafeBy::Watchdog]);
    assert_eq!(hand.drive, myohand_device::hand::Drive::default(), "the outputs safe: braked, no drive");
    // After the reset: no drive until commanded, the reset reported and counted.
    for t in 300..400u64 {
        hand.handle_timeout(t * 1000);
        assert!(hand.drive.duty_permille <= 0, "no closing after the reset at {t} ms: {:?}", hand.drive);
    }
    assert!((hand.plant.aperture_mm() - aperture).abs() < 2.0, "the fingers held where they were");
    assert!(emcy_codes(&mut hand).contains(&0x6010), "EMCY 0x6010 after the watchdog reset");
    assert_eq!(sdo_read(&mut hand, 400_000, 0x2700, 10), 1, "one watchdog reset in the usage statistics");
    let f = hand.figures().unwrap();
    assert_eq!(f.watchdog_resets, 1, "{f:?}");
    assert!(hand.failure.is_none(), "{:?}", hand.failure);
}

/// A panic and a HardFault on the target: each handler puts the outputs in their safe
/// state first, then the watchdog resets the board, and the hand reports it.
#[test]
fn the_panic_and_hardfault_handlers_set_the_safe_outputs() {
    for (fault, by) in [(Inject::Panic, SafeBy::Panic), (Inject::HardFault, SafeBy::HardFault)] {
        let mut hand = target(PlantParams::default());
        let duties = closing(&mut hand, 0, 300);
        assert!(duties.iter().any(|&d| d > 100), "{by:?}: closing first: {duties:?}");
        assert_ne!(hand.drive, myohand_device::hand::Drive::default(), "{by:?}: driven when it crashes");
        let seen = hand.safe_states.len();
        hand.crash(fault).unwrap();
        let reports: Vec<_> = hand.safe_states[seen..].iter().map(|s| s.1).collect();
        assert_eq!(reports.first(), Some(&by), "{by:?}: its handler's report first: {reports:?}");
        assert_eq!(hand.drive, myohand_device::hand::Drive::default(), "{by:?}: the outputs safe");
        assert_eq!(hand.boots, vec![ResetCause::PowerOn, ResetCause::Watchdog], "{by:?}");
        hand.handle_timeout(300_000);
        assert!(hand.drive.duty_permille <= 0, "{by:?}: no closing after the reset");
        assert!(emcy_codes(&mut hand).contains(&0x6010), "{by:?}: the reset reported");
    }
}

/// Malformed lines on the link: each is refused with a BEL and counted, the hand's state and
/// settings unchanged, and the next good line served as if nothing had come before.
#[test]
fn malformed_lines_on_the_link_are_refused_and_lose_nothing() {
    let mut hand = target(PlantParams::default());
    hand.handle_timeout(0);
    let before = sdo_read(&mut hand, 1000, 0x2100, 1);
    let status = hand.status;
    let bad: &[&[u8]] = &[
        b"\r",
        b"x\r",
        b"@\r",
        b"@G1\r",
        b"t8000\r",
        b"t7009\r",
        b"t70010\r",
        b"k1,2,3\r",
        b"k10000,0,0,0,0,0,0,0\r",
        b"k0,0,0,0,0,0,0,2\r",
        b"W9,1\r",
        b"!z\r",
        b"?x\r",
        b"@0\r", // time going back (the target is at 1 ms)
        &[0xFF, 0x00, 0x80, b'\r'],
    ];
    let mut long = vec![b'1'; 300];
    long.push(b'\r');
    let mut n = 0;
    for line in bad.iter().copied().chain([&long[..]]) {
        let answers = hand.raw(line, 1).unwrap();
        assert_eq!(answers, vec![Answer::Refused], "{:?}", String::from_utf8_lossy(line));
        n += 1;
    }
    let f = hand.figures().unwrap();
    assert_eq!(f.refused, n, "every bad line counted: {f:?}");
    assert_eq!(sdo_read(&mut hand, 2000, 0x2100, 1), before, "the settings unchanged");
    hand.handle_timeout(3000);
    assert_eq!((hand.status.state, hand.status.faults), (status.state, status.faults));
    assert_eq!(hand.boots, vec![ResetCause::PowerOn], "no reset");
}

/// Lock-step: the target's time is the host's, so a run is the same tick for tick whatever
/// the host's load (here both cores kept busy through the second run).
#[test]
fn a_run_on_the_target_is_the_same_tick_for_tick_under_load() {
    let text = "name = \"close on a ball\"\nduration_ms = 800\n[[step]]\nat_ms = 0\nnmt_start = true\n\
                [[step]]\nat_ms = 50\nobject = { size_mm = 60.0, stiffness_n_per_mm = 3.0 }\n\
                command = { code = 4, force_dn = 200 }\nrepeat_every_ms = 100\nuntil_ms = 800\n";
    let s = Scenario::parse(text).unwrap();
    let quiet = run_on(&s, target(s.plant_params()), true);
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let burners: Vec<_> = (0..2)
        .map(|_| {
            let stop = stop.clone();
            std::thread::spawn(move || {
                let mut x = 1u64;
                while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                    x = x.wrapping_mul(6364136223846793005).wrapping_add(1);
                }
                x
            })
        })
        .collect();
    let loaded = run_on(&s, target(s.plant_params()), true);
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    burners.into_iter().for_each(|b| drop(b.join()));
    assert!(quiet.1.len() >= 800, "every tick traced: {}", quiet.1.len());
    assert!(quiet.0.observed.peak_true_force_n > 5.0, "a grip happened: {:?}", quiet.0);
    assert_eq!(quiet.1, loaded.1, "the same trace, tick for tick");
    assert_eq!(quiet.0, loaded.0);
}
