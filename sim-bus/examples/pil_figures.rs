//! The firmware's figures on the emulated Cortex-M4F (`tools/pil-figures` runs this beside
//! `tools/budget`'s x86-64 ones): QEMU's `-icount shift=0` counts one instruction per
//! virtual ns, and the board's SysTick runs at 25 MHz of that time, so a count is 40
//! instructions; the workloads are `myohand_device::budget`'s, the same code the host
//! figures run, each measured over many runs less the measuring loop's own cost.
//!
//! First the hand's own work, for the stack's high-water mark: the grip scenario
//! (tests/scenarios/grip_ball.toml) in lock-step, every SDO and PDO of it; the stack figures
//! are read before the workloads, whose bench (a second node and hand) is built on the stack.

use myohand_device::budget::Workload;
use myohand_sim::pil::{default_image, PilHand};
use myohand_sim::scenario::{run_on_then, Scenario};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let runs: u32 = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(2000);
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let s = Scenario::parse(&std::fs::read_to_string(root.join("tests/scenarios/grip_ball.toml"))?)?;
    let hand = PilHand::start(&default_image(), s.plant_params(), 1)?;
    run_on_then(&s, hand, false, |hand| report(&s, hand, runs))
}

fn report(s: &Scenario, hand: &mut PilHand, runs: u32) -> Result<(), Box<dyn std::error::Error>> {
    let figures = hand.figures()?;
    let summary = myohand_sim::scenario::ScenarioHand::finish(hand);
    let instr_per_count = 1e9 / figures.clock_hz as f64;
    println!("scenario {} on the target: {} ({} requests)", s.name, summary.0.final_state, figures.requests);
    println!(
        "longest_request_instructions {:.0} (one request served: a tick, a frame or a time step)",
        figures.max_request_counts as f64 * instr_per_count
    );
    println!("stack_bytes {}", figures.stack_bytes);
    println!(
        "stack_used_bytes {} (serving; goal 8192: {:.2} of it)",
        figures.stack_used_bytes,
        figures.stack_used_bytes as f64 / 8192.0
    );
    println!("boot_stack_used_bytes {} (building the node and the hand, once)", figures.boot_stack_used_bytes);
    for (w, goal) in [(Workload::Tick, 3000.0), (Workload::Sdo, 5000.0), (Workload::Control, 10_000.0)] {
        let counts = hand.workload(w, runs)?;
        let per = counts as f64 * instr_per_count / runs as f64;
        println!(
            "thumb2_instructions_per_{} {:.0} (goal {goal:.0}: {:.2} of it; {runs} runs)",
            w.name(),
            per,
            per / goal
        );
    }
    Ok(())
}
