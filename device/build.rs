//! Samples the hand's kinematics (`myohand-kinematics`, in f64 on the build host) into the
//! tables the firmware interpolates every control tick: the mechanism is fixed by the paper's
//! dimensions, so the tables are constants and the image carries neither the loop-closure
//! and cable solvers nor the double-precision trigonometry they need (about 20 KB of the
//! STM32G431's 96 KiB; see BENCHMARKS.md, firmware size).

use std::fmt::Write as _;

use myohand_kinematics::{CableHand, FourBar, GripMode, Mechanism};

/// Samples along the stroke, closed contact to open stop.
const SAMPLES: usize = 48;
/// Force per N.m is capped here (the four-bar's tangential contact makes it unbounded): a
/// large value only makes the force estimate, and so the stop, come earlier.
const MAX_FORCE_PER_NM: f32 = 30.0;

fn table<M: Mechanism>(name: &str, m: &M, out: &mut String) {
    let (lo, hi) = m.finger_range();
    let mut aperture = [0f32; SAMPLES];
    let mut force = [0f32; SAMPLES];
    for i in 0..SAMPLES {
        let a = lo + (hi - lo) * i as f64 / (SAMPLES - 1) as f64;
        if let Ok(s) = m.state(a) {
            aperture[i] = s.aperture_mm as f32;
            force[i] = (s.grip_force_n(1.0) as f32).min(MAX_FORCE_PER_NM);
        }
    }
    // `{:?}` prints the shortest literal that reads back as the same f32.
    writeln!(
        out,
        "/// Sampled at build time from `myohand-kinematics`.\npub const {name}: Table = Table {{\n    closed_deg: {:?},\n    open_deg: {:?},\n    aperture_mm: {aperture:?},\n    force_per_nm: {force:?},\n}};",
        lo.to_degrees() as f32,
        hi.to_degrees() as f32,
    )
    .unwrap();
}

fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-changed=kinematics/src");
    let mut out = String::new();
    writeln!(out, "/// Samples along the stroke, closed contact to open stop.\npub const SAMPLES: usize = {SAMPLES};")
        .unwrap();
    writeln!(out, "/// The cap on the force per N.m (the four-bar's tangential contact makes it unbounded).\npub const MAX_FORCE_PER_NM: f32 = {MAX_FORCE_PER_NM:?};").unwrap();
    table("FOUR_BAR", &FourBar::paper(), &mut out);
    table("CABLE_OPPOSED", &CableHand::paper(GripMode::Opposed), &mut out);
    table("CABLE_LATERAL", &CableHand::paper(GripMode::Lateral), &mut out);
    let path = std::path::Path::new(&std::env::var("OUT_DIR").unwrap()).join("mechanism_tables.rs");
    std::fs::write(path, out).unwrap();
}
