//! The force limit, measured where the patient feels it: the plant's true contact force,
//! sampled every 100 us, against the tuned maximum of the grip mode the plant is in.
//!
//! The real firmware (node and hand application) drives the simulated plant on the virtual
//! bus; a scripted master starts it, sets the tuned maxima through the access key, sends
//! heartbeats every 100 ms throughout and streams random commands every 50 ms, to the end.
//! Drawn at random:
//! - the tuned maxima of both grips over their whole range (5-100 N), and the grip;
//! - the object: soft to stiff with the glove, or rigid and bare (no glove at all);
//! - the plant within a production hand's tolerances: motor constant and resistance
//!   +-20 %, gear efficiency +-15 %, glove stiffness x0.5 to x2; and the pack's resistance
//!   (0.05-0.3 ohm) and the current sense's noise (0.5-3 counts), which the sensor checks
//!   were not tuned on;
//! - (second property) one sensor stuck, 20 % off or open, at a random time of a grip.
//!
//! The bound: the peak true force at most 1.10 times the tuned maximum, in every case.
//! `MYOHAND_FUZZ=1` runs the volume quoted in BENCHMARKS.md.

use myohand_od::table::command;
use myohand_sim::scenario::{
    run_in_process, CommandSpec, NmtStep, ObjectSpec, PlantSpec, Scenario, SdoWriteSpec, SensorSpec, Step, Summary,
};
use proptest::prelude::*;

const BOUND: f64 = 1.10;

/// `MYOHAND_FORCE_CASES` cases if set (the test command's release run), the fuzz volume with
/// `MYOHAND_FUZZ`, else a quick run.
fn cases(normal: u32, fuzz: u32) -> u32 {
    if let Some(n) = std::env::var("MYOHAND_FORCE_CASES").ok().and_then(|v| v.parse().ok()) {
        n
    } else if std::env::var("MYOHAND_FUZZ").is_ok() {
        fuzz
    } else {
        normal
    }
}

#[derive(Clone, Debug)]
struct Grip {
    code: u8,
    speed: u16,
    force_dn: u16,
    aperture_dmm: u16,
    ms: u64,
}

fn grip() -> impl Strategy<Value = Grip> {
    let closing = prop_oneof![
        3 => Just(command::FORCE),
        2 => Just(command::CLOSE),
        1 => Just(command::APERTURE),
    ];
    let code =
        prop_oneof![6 => closing, 1 => Just(command::OPEN), 1 => Just(command::RELEASE), 1 => Just(command::STOP)];
    (code, prop_oneof![Just(1000u16), 100u16..=1000], 0u16..=1500, 0u16..=1000, 100u64..1500)
        .prop_map(|(code, speed, force_dn, aperture_dmm, ms)| Grip { code, speed, force_dn, aperture_dmm, ms })
}

#[derive(Clone, Debug)]
struct Case {
    max_opposed_dn: i64,
    max_lateral_dn: i64,
    /// The squeeze speed (0x2100:9, per mille, 10-1000), the prosthetist's to tune too.
    squeeze_permille: i64,
    lateral: bool,
    object: ObjectSpec,
    plant: PlantSpec,
    grips: Vec<Grip>,
}

fn object(lateral: bool) -> impl Strategy<Value = ObjectSpec> {
    let size = if lateral { 3.0..36.0 } else { 5.0..95.0 };
    (size, prop_oneof![Just(None), (-0.3f64..3.0).prop_map(|e| Some(10f64.powf(e)))])
        .prop_map(|(size_mm, k)| ObjectSpec { size_mm, rigid: k.is_none(), stiffness_n_per_mm: k })
}

fn plant() -> impl Strategy<Value = PlantSpec> {
    // And what the sensor checks were not tuned on: the pack's resistance 0.05-0.3 ohm, the
    // current sense's noise 0.5-3 counts.
    (0.8f64..=1.2, 0.8f64..=1.2, 0.85f64..=1.15, 0.5f64..=2.0, 0.4f64..=2.5, 0.5f64..=3.0).prop_map(plant_spec)
}

/// The plant of (torque constant, resistance, efficiency, glove, pack resistance, current
/// noise) scales.
fn plant_spec((kt, r, eta, glove, pack, noise): (f64, f64, f64, f64, f64, f64)) -> PlantSpec {
    PlantSpec {
        kt_scale: kt,
        resistance_scale: r,
        efficiency_scale: eta,
        glove_stiffness_scale: glove,
        pack_resistance_scale: pack,
        current_noise_scale: noise,
    }
}

/// A case: the plant within its tolerances or nominal, and the squeeze speed as a
/// prosthetist may tune it (its default 150 half the time, its top a quarter).
fn case(tolerances: bool) -> impl Strategy<Value = Case> {
    let p = if tolerances { plant().boxed() } else { Just(PlantSpec::default()).boxed() };
    let squeeze = prop_oneof![2 => Just(150i64), 1 => 10i64..=1000, 1 => Just(1000i64)];
    (50i64..=1000, 50i64..=1000, squeeze, any::<bool>(), p, proptest::collection::vec(grip(), 1..6)).prop_flat_map(
        |(max_opposed_dn, max_lateral_dn, squeeze_permille, lateral, plant, grips)| {
            object(lateral).prop_map(move |object| Case {
                max_opposed_dn,
                max_lateral_dn,
                squeeze_permille,
                lateral,
                object,
                plant,
                grips: grips.clone(),
            })
        },
    )
}

/// The case as a scenario: start and settings at 0, the thumb and the object by 400 ms,
/// then the commands, each streamed every 50 ms for its time; `extra` steps on top.
fn scenario(c: &Case, extra: Vec<Step>) -> Scenario {
    let write = |sub, value| SdoWriteSpec { index: 0x2100, sub, value };
    let mut steps = vec![
        Step { at_ms: 0, nmt_start: true, sdo_write: Some(write(1, c.max_opposed_dn)), ..Default::default() },
        Step { at_ms: 10, sdo_write: Some(write(2, c.max_lateral_dn)), ..Default::default() },
        Step { at_ms: 15, sdo_write: Some(write(9, c.squeeze_permille)), ..Default::default() },
        Step { at_ms: 20, thumb_deg: Some(if c.lateral { 90.0 } else { 0.0 }), ..Default::default() },
        Step { at_ms: 400, object: Some(c.object.clone()), ..Default::default() },
    ];
    let mut t = 450;
    for g in &c.grips {
        steps.push(Step {
            at_ms: t,
            command: Some(CommandSpec {
                code: g.code,
                speed_permille: g.speed,
                aperture_dmm: g.aperture_dmm,
                force_dn: g.force_dn,
            }),
            repeat_every_ms: Some(50),
            until_ms: Some(t + g.ms - 1),
            ..Default::default()
        });
        t += g.ms;
    }
    steps.extend(extra);
    steps.sort_by_key(|s| s.at_ms);
    let s = Scenario { name: "force limit".into(), node_id: None, duration_ms: t + 300, plant: Some(c.plant), steps };
    s.check().expect("a valid scenario");
    s
}

fn check_bound(c: &Case, scenario: &Scenario) -> Result<Summary, TestCaseError> {
    let s = run_in_process(scenario);
    let o = &s.observed;
    let tuned = [c.max_opposed_dn as f64 / 10.0, c.max_lateral_dn as f64 / 10.0];
    prop_assert!(tuned.contains(&o.max_force_setting_n), "the settings took effect: {o:?}");
    prop_assert!(
        o.peak_true_force_n <= BOUND * o.max_force_setting_n,
        "true peak {:.2} N over {:.2} x the tuned {:.1} N (estimated {:.1} N; EMCY {:x?}); the case as a scenario \
         (myohand-sim --scenario FILE --in-process --trace t.csv):\n{}",
        o.peak_true_force_n,
        BOUND,
        o.max_force_setting_n,
        o.peak_estimated_force_n,
        o.emcy,
        scenario.to_toml()
    );
    Ok(s)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(cases(200, 20_000)))]

    #[test]
    fn the_true_force_stays_within_the_bound_whatever_the_maximum_object_and_tolerances(c in case(true)) {
        let s = check_bound(&c, &scenario(&c, vec![]))?;
        // And no sensor is blamed when none failed: the plausibility checks hold on every
        // plant within its tolerances.
        let blamed: Vec<u16> = s.observed.emcy.iter().copied().filter(|c| c & 0xFF00 == 0x7300).collect();
        prop_assert!(blamed.is_empty(), "a sensor fault with good sensors: {:04X?}\n{}", blamed, scenario(&c, vec![]).to_toml());
    }
}

#[derive(Clone, Debug)]
struct Fault {
    sensor: &'static str,
    mode: &'static str,
    value: Option<f64>,
    /// When, as a share of the commands' time.
    at: f64,
}

fn fault() -> impl Strategy<Value = Fault> {
    // The over-current trip's comparator too (sim-bus plant::Sensor::Trip): open, it never
    // trips and the current reading alone holds the limit.
    let sensor =
        prop_oneof![Just("battery"), Just("current"), Just("finger"), Just("thumb"), Just("temperature"), Just("trip")];
    (sensor, 0u8..3, 0.0f64..1.0, 0.0f64..1.0, any::<bool>()).prop_map(|(sensor, m, x, at, low)| {
        let (mode, value) = match m {
            0 => {
                // Stuck anywhere in the sensor's span; a current half the time at what a
                // freely closing motor draws (0-0.4 A), the reading that hides a contact best.
                let span = match sensor {
                    "battery" => 10.0,
                    "current" | "trip" if low => 0.4,
                    "current" | "trip" => 15.0,
                    "finger" | "thumb" => 100.0,
                    _ => 60.0,
                };
                ("stuck", Some(x * span))
            }
            1 => ("offset", Some(if x < 0.5 { -0.2 } else { 0.2 })),
            _ => ("open", None),
        };
        Fault { sensor, mode, value, at }
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(cases(200, 20_000)))]

    #[test]
    fn one_sensor_stuck_off_or_open_during_a_grip_keeps_the_bound(
        c in case(false),
        f in fault(),
        plant in prop_oneof![Just(PlantSpec::default()), plant_at_edges()],
    ) {
        // The single fault on the nominal plant, and on the plant at the edges of its
        // tolerances (where the estimate's margins are spent).
        let c = Case { plant, ..c };
        let commands_ms: u64 = c.grips.iter().map(|g| g.ms).sum();
        let step = Step {
            at_ms: 450 + (f.at * commands_ms as f64) as u64,
            sensor: Some(SensorSpec { name: f.sensor.into(), mode: f.mode.into(), value: f.value }),
            ..Default::default()
        };
        let s = check_bound(&c, &scenario(&c, vec![step]))?;
        // An open sensor (the reading at its rail or, for the battery, 0 V) is reported
        // whatever the hand does, with its own EMCY. (An open current sense reads 0 A, which
        // is plausible at rest: it is found when the motor closes; a stuck or offset reading
        // is found only when it contradicts the others, docs/safety.md.)
        let own = match f.sensor {
            "finger" => Some(0x7300u16),
            "battery" => Some(0x7320),
            "thumb" => Some(0x7330),
            "temperature" => Some(0x7340),
            _ => None,
        };
        if let (Some(code), "open") = (own, f.mode) {
            prop_assert!(s.observed.emcy.contains(&code), "{} open, EMCY {:04X} not sent: {:04X?}", f.sensor, code, s.observed.emcy);
        }
    }
}

/// The unit's calibration entries and their bands (od's `band`): every value the dictionary
/// allows the manufacturer's key to write. (But the current sense's offset, which stays at
/// the plant's true 0: one count off reads a free motor as drawing nothing, and the hand
/// blames the sense at once, so a random offset would leave nothing gripped to measure;
/// its band's ends are the deterministic test's.)
const CALIBRATION: [(u16, u8, (i64, i64)); 21] = {
    use myohand_od::table::band::*;
    [
        (0x2300, 8, MOTOR_RESISTANCE),
        (0x2500, 4, FULL_VOLTAGE),
        (0x2500, 5, PLAUSIBLE_MIN),
        (0x2600, 1, CURRENT_GAIN),
        (0x2600, 3, BATTERY_GAIN),
        (0x2600, 4, TEMPERATURE_GAIN),
        (0x2600, 5, FINGER_OFFSET),
        (0x2600, 6, ANGLE_GAIN),
        (0x2600, 7, THUMB_OFFSET),
        (0x2600, 8, ANGLE_GAIN),
        (0x2600, 9, THUMB_OPPOSED_MAX),
        (0x2600, 10, THUMB_LATERAL_MIN),
        (0x2800, 1, TORQUE_CONSTANT),
        (0x2800, 2, NO_LOAD_CURRENT),
        (0x2800, 3, GEAR_RATIO),
        (0x2800, 4, GEAR_EFFICIENCY),
        (0x2800, 5, TRANSMISSION_EFFICIENCY),
        (0x2800, 6, EFFICIENCY_TOLERANCE),
        (0x2800, 7, TORQUE_CONSTANT_TOLERANCE),
        (0x2800, 8, ROTOR_INERTIA),
        (0x2800, 9, TRANSMISSION_STIFFNESS),
    ]
};

/// A value of a band: either end (where the bugs live) or anywhere between.
fn in_band(b: (i64, i64)) -> impl Strategy<Value = i64> {
    prop_oneof![3 => Just(b.0), 3 => Just(b.1), 1 => b.0..=b.1]
}

/// Writes of calibration values from 100 ms, stored (0x1010 sub 4 for the calibration, sub 1
/// for the settings the scenario wrote before), then a reset node at 200 ms and a start.
fn calibration_steps(values: impl Iterator<Item = (u16, u8, i64)>) -> Vec<Step> {
    let save = |at_ms, sub| Step {
        at_ms,
        sdo_write: Some(SdoWriteSpec { index: 0x1010, sub, value: myohand_od::table::STORE_SIGNATURE as i64 }),
        ..Default::default()
    };
    let mut steps: Vec<Step> = values
        .enumerate()
        .map(|(i, (index, sub, value))| Step {
            at_ms: 100 + 2 * i as u64,
            sdo_write: Some(SdoWriteSpec { index, sub, value }),
            ..Default::default()
        })
        .collect();
    steps.push(save(160, 4));
    steps.push(save(162, 1));
    steps.push(Step { at_ms: 200, nmt: Some(NmtStep::ResetNode), ..Default::default() });
    steps.push(Step { at_ms: 300, nmt_start: true, ..Default::default() });
    steps
}

/// The plant at the edges of its tolerances: each constant at one end.
fn plant_at_edges() -> impl Strategy<Value = PlantSpec> {
    let edge = |lo: f64, hi: f64| prop_oneof![Just(lo), Just(hi)];
    (edge(0.8, 1.2), edge(0.8, 1.2), edge(0.85, 1.15), edge(0.5, 2.0), 0.4f64..=2.5, 0.5f64..=3.0).prop_map(plant_spec)
}

/// The case with the plant given, the calibration written with the manufacturer's key
/// (`values` in [`CALIBRATION`]'s order), stored with the settings and taken in by a reset
/// (as at production: a gain changed under a running hand is a jump of its reading, which
/// the sensor checks blame), and a sensor fault during the grips.
fn calibrated(c: Case, plant: PlantSpec, values: [i64; 21], f: Option<Fault>) -> (Case, Scenario) {
    let c = Case { plant, ..c };
    let mut extra = calibration_steps(CALIBRATION.iter().zip(values).map(|(&(index, sub, _), v)| (index, sub, v)));
    if let Some(f) = f {
        let commands_ms: u64 = c.grips.iter().map(|g| g.ms).sum();
        extra.push(Step {
            at_ms: 450 + (f.at * commands_ms as f64) as u64,
            sensor: Some(SensorSpec { name: f.sensor.into(), mode: f.mode.into(), value: f.value }),
            ..Default::default()
        });
    }
    let sc = scenario(&c, extra);
    (c, sc)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(cases(100, 10_000)))]

    /// Every calibration value in its band (written with the manufacturer's key before the
    /// first grip), the tuned maxima and squeeze speed anywhere in range, the plant at the
    /// edges of its tolerances, and half the time one sensor fault during the grips: the
    /// plant's true force within the bound.
    #[test]
    fn the_bound_holds_at_every_calibration_the_dictionary_allows(
        c in case(false),
        plant in plant_at_edges(),
        values in CALIBRATION.map(|(_, _, b)| in_band(b)),
        f in proptest::option::of(fault()),
    ) {
        let (c, sc) = calibrated(c, plant, values, f);
        let s = check_bound(&c, &sc)?;
        // The calibration took effect (the scenario wrote it with the right key).
        prop_assert!(
            s.observed.sdo_aborts == 0,
            "a calibration write was refused: {:?}\n{}",
            s.observed,
            sc.to_toml()
        );
    }
}

/// Issue 30's finding: the plant at its tolerance edge (kt +20 %, R -20 %, efficiency +15 %,
/// a full pack) with the battery read 20 % low from the start made the back-EMF measurement
/// of the torque constant low, the estimate 14 % low, and a rigid object 1.115 x the limit.
/// Twenty objects from 30 to 49 mm, two grips each (the second with the motor measured).
#[test]
fn a_battery_read_low_on_the_strongest_plant_keeps_the_bound() {
    let strongest = plant_spec((1.2, 0.8, 1.15, 1.0, 1.0, 1.0));
    let mut worst: f64 = 0.0;
    for size in 30..50 {
        let closing = Grip { code: command::FORCE, speed: 1000, force_dn: 1500, aperture_dmm: 0, ms: 1200 };
        let open = Grip { code: command::OPEN, speed: 1000, force_dn: 0, aperture_dmm: 0, ms: 800 };
        let c = Case {
            max_opposed_dn: 150,
            max_lateral_dn: 150,
            squeeze_permille: 150,
            lateral: false,
            object: ObjectSpec { size_mm: size as f64, rigid: true, stiffness_n_per_mm: None },
            plant: strongest,
            grips: vec![closing.clone(), open, closing],
        };
        // Read low from the hand's start: the fault at once, then a reset (the maxima stored
        // first) so that the hand boots with it and blames nothing.
        let low = vec![
            Step {
                at_ms: 1,
                sensor: Some(SensorSpec { name: "battery".into(), mode: "offset".into(), value: Some(-0.2) }),
                ..Default::default()
            },
            Step {
                at_ms: 100,
                sdo_write: Some(SdoWriteSpec {
                    index: 0x1010,
                    sub: 1,
                    value: myohand_od::table::STORE_SIGNATURE as i64,
                }),
                ..Default::default()
            },
            Step { at_ms: 200, nmt: Some(NmtStep::ResetNode), ..Default::default() },
            Step { at_ms: 300, nmt_start: true, ..Default::default() },
        ];
        let s = check_bound(&c, &scenario(&c, low)).unwrap_or_else(|e| panic!("{size} mm: {e}"));
        assert!(
            !s.observed.emcy[1..].iter().any(|&e| e & 0xFF00 == 0x7300),
            "blamed after the reset: {:04X?}",
            s.observed.emcy
        );
        worst = worst.max(s.observed.peak_true_force_n / s.observed.max_force_setting_n);
    }
    assert!(worst > 0.6, "the hand gripped: {worst}");
}

/// Issue 30: a finger sensor stuck while the hand closes freely was a silent false grip
/// ("gripping" at 97 mm, no fault): the backstop took the still finger for a held grip. Now
/// the motor's own equation (a current seen, the voltage not spent on it) says the rotor
/// turns, no grip is made, and the sensor checks find the contradiction: a sensor fault
/// reported on the bus (0x7300, or 0x7310 where the two cannot be told apart at a low drive,
/// docs/safety.md), the hand in its fault state. Stuck at every angle of the stroke's open
/// half, at every moment of the first 150 ms of a closing, with no object to grip.
#[test]
fn a_finger_sensor_stuck_while_closing_is_a_fault_never_a_grip() {
    for at_ms in (455..=600).step_by(15) {
        for stuck_deg in [80.0, 82.0, 84.0, 85.0, 86.0, 87.0] {
            let steps = vec![
                Step { at_ms: 0, nmt_start: true, ..Default::default() },
                Step {
                    at_ms,
                    sensor: Some(SensorSpec { name: "finger".into(), mode: "stuck".into(), value: Some(stuck_deg) }),
                    ..Default::default()
                },
                Step {
                    at_ms: 450,
                    command: Some(CommandSpec {
                        code: command::FORCE,
                        speed_permille: 1000,
                        aperture_dmm: 0,
                        force_dn: 300,
                    }),
                    repeat_every_ms: Some(50),
                    until_ms: Some(2400),
                    ..Default::default()
                },
            ];
            let s = Scenario { name: "stuck finger".into(), node_id: None, duration_ms: 2500, plant: None, steps };
            let o = run_in_process(&s);
            let blamed = o.observed.emcy.iter().any(|&e| e == 0x7300 || e == 0x7310);
            assert!(
                blamed && o.final_state == "fault",
                "stuck at {stuck_deg} deg from {at_ms} ms: {} with EMCY {:04X?}",
                o.final_state,
                o.observed.emcy
            );
        }
    }
}

/// The calibration property has something to measure: most of its cases grip (a case whose
/// calibration or sensor fault the hand blames at once holds the bound by gripping nothing).
#[test]
fn most_calibrated_cases_grip() {
    use proptest::strategy::ValueTree;
    let mut runner = proptest::test_runner::TestRunner::deterministic();
    let n = 60;
    let gripped = (0..n)
        .filter(|_| {
            let mut draw = || {
                let c = case(false).new_tree(&mut runner).unwrap().current();
                let plant = plant_at_edges().new_tree(&mut runner).unwrap().current();
                let values = CALIBRATION.map(|(_, _, b)| in_band(b)).new_tree(&mut runner).unwrap().current();
                let f = proptest::option::of(fault()).new_tree(&mut runner).unwrap().current();
                calibrated(c, plant, values, f).1
            };
            run_in_process(&draw()).observed.peak_true_force_n > 0.5
        })
        .count();
    assert!(gripped * 100 >= n * 35, "{gripped} of {n} cases gripped");
}

/// The calibration that lowers every layer of the limit at once, by the physics of each
/// constant (not by the firmware's code): the weakest motor, the lowest gear ratio and
/// efficiencies with the least tolerances, the largest no-load current and resistance, the
/// lowest full-charge voltage, the current sense reading low; on the strongest plant (torque constant +20 %, resistance -20 %, efficiency +15 %),
/// rigid and soft objects, both grips, maxima from 5 to 100 N, and the prosthetist's fastest
/// squeeze. The plant's true force within the bound. And with the current sense's offset at
/// the top of its band as well (it takes the most off every reading), the sense reads a free
/// motor's few counts as nothing: the hand blames the sense (EMCY 0x7310) and never grips.
#[test]
fn the_bound_holds_at_the_calibration_that_lowers_every_estimate_on_the_strongest_plant() {
    use myohand_od::table::band::*;
    let worst: [(u16, u8, i64); 10] = [
        (0x2800, 1, TORQUE_CONSTANT.0),
        (0x2800, 2, NO_LOAD_CURRENT.1),
        (0x2800, 3, GEAR_RATIO.0),
        (0x2800, 4, GEAR_EFFICIENCY.0),
        (0x2800, 5, TRANSMISSION_EFFICIENCY.0),
        (0x2800, 6, EFFICIENCY_TOLERANCE.0),
        (0x2800, 7, TORQUE_CONSTANT_TOLERANCE.0),
        (0x2300, 8, MOTOR_RESISTANCE.1),
        (0x2500, 4, FULL_VOLTAGE.0),
        (0x2600, 1, CURRENT_GAIN.0),
    ];
    let strongest = plant_spec((1.2, 0.8, 1.15, 1.0, 1.0, 1.0));
    let mut worst_ratio: f64 = 0.0;
    for offset in [0, CURRENT_OFFSET.1] {
        for lateral in [false, true] {
            for max_dn in [50i64, 150, 400, 1000] {
                for object in [
                    ObjectSpec { size_mm: if lateral { 20.0 } else { 40.0 }, rigid: true, stiffness_n_per_mm: None },
                    ObjectSpec {
                        size_mm: if lateral { 20.0 } else { 60.0 },
                        rigid: false,
                        stiffness_n_per_mm: Some(5.0),
                    },
                ] {
                    let c = Case {
                        max_opposed_dn: max_dn,
                        max_lateral_dn: max_dn,
                        squeeze_permille: 1000,
                        lateral,
                        object,
                        plant: strongest,
                        grips: vec![Grip {
                            code: command::FORCE,
                            speed: 1000,
                            force_dn: 1500,
                            aperture_dmm: 0,
                            ms: 1500,
                        }],
                    };
                    let extra = calibration_steps(worst.iter().copied().chain([(0x2600, 2, offset)]));
                    let sc = scenario(&c, extra);
                    let s = check_bound(&c, &sc).unwrap_or_else(|e| panic!("{e}"));
                    assert_eq!(s.observed.sdo_aborts, 0, "the calibration was written");
                    if offset == 0 {
                        worst_ratio = worst_ratio.max(s.observed.peak_true_force_n / s.observed.max_force_setting_n);
                    } else {
                        assert!(s.observed.emcy.contains(&0x7310), "the sense blamed: {:04X?}", s.observed.emcy);
                        assert!(s.observed.peak_true_force_n < 0.5, "no grip: {} N", s.observed.peak_true_force_n);
                    }
                }
            }
        }
    }
    assert!(worst_ratio > 0.5, "the hand gripped: {worst_ratio}");
}

/// The figures BENCHMARKS.md quotes: `MYOHAND_FORCE_STATS=N cargo test --release -p myohand-sim
/// --test force_limit figures -- --ignored --nocapture` runs N random cases of each property
/// and prints the peak true force over the tuned maximum (worst, 99th percentile, median),
/// by sensor fault, and the grip a nominal hand gives.
#[test]
#[ignore]
fn figures() {
    use proptest::strategy::ValueTree;
    use proptest::test_runner::TestRunner;
    let n: usize = std::env::var("MYOHAND_FORCE_STATS").ok().and_then(|v| v.parse().ok()).unwrap_or(1000);
    let mut runner = TestRunner::deterministic();
    let mut by: std::collections::BTreeMap<String, Vec<f64>> = Default::default();
    for i in 0..3 * n {
        let (name, sc, c) = if i < n {
            let c = case(true).new_tree(&mut runner).unwrap().current();
            ("tolerances".to_string(), scenario(&c, vec![]), c)
        } else if i < 2 * n {
            let c = case(false).new_tree(&mut runner).unwrap().current();
            let plant = plant_at_edges().new_tree(&mut runner).unwrap().current();
            let values = CALIBRATION.map(|(_, _, b)| in_band(b)).new_tree(&mut runner).unwrap().current();
            let f = proptest::option::of(fault()).new_tree(&mut runner).unwrap().current();
            let (c, sc) = calibrated(c, plant, values, f);
            ("calibration, edges".to_string(), sc, c)
        } else {
            let c = case(false).new_tree(&mut runner).unwrap().current();
            let f = fault().new_tree(&mut runner).unwrap().current();
            let commands_ms: u64 = c.grips.iter().map(|g| g.ms).sum();
            let step = Step {
                at_ms: 450 + (f.at * commands_ms as f64) as u64,
                sensor: Some(SensorSpec { name: f.sensor.into(), mode: f.mode.into(), value: f.value }),
                ..Default::default()
            };
            (format!("{} {}", f.sensor, f.mode), scenario(&c, vec![step]), c)
        };
        let _ = c;
        let o = run_in_process(&sc).observed;
        if name.starts_with("calibration") {
            eprintln!("CAL {:.2} {:04X?}", o.peak_true_force_n, o.emcy);
        }
        if o.peak_true_force_n > 0.5 {
            by.entry(name).or_default().push(o.peak_true_force_n / o.max_force_setting_n);
        }
    }
    // The grip a nominal hand gives at its tuned maximum: a stiff object in the glove, the
    // first grip after start-up (a small maximum approaches too slowly to measure the motor
    // on the way, and keeps the constant's whole tolerance).
    for lateral in [false, true] {
        let mut row = vec![];
        for max_dn in [100i64, 200, 400, 800] {
            let c = Case {
                max_opposed_dn: max_dn,
                max_lateral_dn: max_dn,
                squeeze_permille: 150,
                lateral,
                object: ObjectSpec {
                    size_mm: if lateral { 20.0 } else { 50.0 },
                    stiffness_n_per_mm: Some(50.0),
                    rigid: false,
                },
                plant: PlantSpec::default(),
                grips: vec![Grip { code: command::FORCE, speed: 1000, force_dn: 1500, aperture_dmm: 0, ms: 1500 }],
            };
            let o = run_in_process(&scenario(&c, vec![])).observed;
            row.push(format!("{:.0} N: {:.2}", max_dn as f64 / 10.0, o.peak_true_force_n / o.max_force_setting_n));
        }
        println!("nominal grip at its maximum, {}: {}", if lateral { "lateral" } else { "opposed" }, row.join(", "));
    }
    for (name, mut v) in by {
        v.sort_by(|a, b| a.partial_cmp(b).unwrap());
        let q = |p: f64| v[((v.len() - 1) as f64 * p) as usize];
        let over = v.iter().filter(|&&x| x > BOUND).count();
        println!(
            "{name:22} cases {:5}  worst {:.3}  p99 {:.3}  median {:.3}  over {BOUND}: {over}",
            v.len(),
            q(1.0),
            q(0.99),
            q(0.5)
        );
    }
}
