//! `myohand test`: the hand's closing time and grip force, measured from its own status
//! stream (TPDO1: state, grip mode, aperture, force, current).

use std::path::Path;

use myohand_od::pdo::{rpdo1_cob_id, tpdo_cob_id, GripCommand, HandHealth, HandStatus};
use myohand_wire::CanFrame;

use crate::client::Client;
use crate::report::{ClosingTime, GripForce};

use myohand_master::bench::Procedure;
pub use myohand_master::bench::Sample;

/// A TPDO1 of `node` as a sample, with its grip mode.
fn tpdo1(node: u8, t_us: u64, f: &CanFrame) -> Option<(Sample, u8)> {
    let s = HandStatus::decode(f.data()).filter(|_| f.id() == tpdo_cob_id(1, node))?;
    let sample = Sample {
        t_us,
        state: s.state,
        aperture_mm: s.aperture_mm(),
        force_n: s.force_n(),
        current_a: s.current_ma() / 1000.0,
    };
    Some((sample, s.grip_mode))
}

/// Runs a test procedure ([`myohand_master::bench`]): its command streamed every 100 ms
/// (and at once at each new phase), the TPDO1 samples fed to it; a progress bar when the
/// terminal shows one.
fn run(c: &mut Client, mut p: Procedure) -> anyhow::Result<Procedure> {
    let node = c.node;
    let (_, _, all) = p.progress();
    let bar = indicatif::ProgressBar::new(all);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{msg:>12} [{bar:30}] {pos}/{len} ms")
            .expect("style")
            .progress_chars("=> "),
    );
    if !std::io::IsTerminal::is_terminal(&std::io::stderr()) {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let mut next_send = 0u64;
    loop {
        let now = c.link()?.now_us();
        let phase_before = p.phase();
        let Some(phase) = p.due(now) else { break };
        if now >= next_send || p.phase() != phase_before {
            let cmd = GripCommand { force_dn: phase.force_dn, ..GripCommand::new(phase.code) };
            c.link()?.send(CanFrame::new(rpdo1_cob_id(node), &cmd.encode()).expect("RPDO1"));
            next_send = now + 100_000;
        }
        for (t, f) in c.wait(10) {
            if let Some((s, _)) = tpdo1(node, t, &f) {
                p.sample(s);
            }
        }
        let (label, done, _) = p.progress();
        bar.set_message(label.unwrap_or("").to_string());
        bar.set_position(done);
    }
    bar.finish_and_clear();
    Ok(p)
}

fn start(c: &mut Client) -> anyhow::Result<()> {
    c.start_node()?;
    c.wait(10);
    Ok(())
}

/// Opens fully, then closes at full speed: the time from the command to contact.
pub fn closing_time(c: &mut Client) -> anyhow::Result<ClosingTime> {
    start(c)?;
    Ok(run(c, Procedure::closing_time())?.closing_time_result()?)
}

/// Closes on an object (a force gauge) at full force; force and current along the stroke.
pub fn grip_force(c: &mut Client, out: Option<&Path>) -> anyhow::Result<GripForce> {
    start(c)?;
    if let Some(h) = c.link()?.sim_hand() {
        // The simulated prosthetist holds a force gauge: 40 mm, 10 N/mm.
        h.plant.set_object(Some(myohand_sim::plant::Object::soft(40.0, 10.0)));
    }
    let mut r = run(c, Procedure::grip_force())?.grip_force_result()?;
    if let Some(dir) = out {
        std::fs::create_dir_all(dir)?;
        crate::plot::register_font()?;
        let force: Vec<(f64, f64)> = r.stroke.iter().map(|s| (s.0, s.1)).collect();
        let current: Vec<(f64, f64)> = r.stroke.iter().map(|s| (s.0, s.2 * 10.0)).collect();
        r.plots = crate::plot::lines(
            dir,
            "grip_force",
            "Grip force and motor current along the stroke",
            "aperture (mm)",
            "force (N), current (0.1 A)",
            &[("grip force (N)".into(), force), ("motor current (0.1 A)".into(), current)],
        )?
        .into_iter()
        .map(|p| p.display().to_string())
        .collect();
    }
    Ok(r)
}

/// `monitor`: the hand's live status from its TPDOs (and EMCYs), for `ms`; every sample into
/// `csv` when given; a table redrawn in place on a terminal, a line per `every_ms` otherwise.
pub fn monitor(c: &mut Client, ms: u64, every_ms: u64, csv: Option<&Path>) -> anyhow::Result<usize> {
    use std::io::Write;
    if c.via_gateway() {
        return monitor_by_sdo(c, ms, every_ms, csv);
    }
    start(c)?;
    let node = c.node;
    let mut file = csv_file(csv)?;
    let mut screen = crate::dashboard::Dashboard::new(node);
    let (mut faults, mut battery_v, mut mode) = (0u32, 0.0f64, 0u8);
    let t0 = c.link()?.now_us();
    let mut rows = 0;
    let mut last: Option<Sample> = None;
    let mut next_print = 0u64;
    while c.link()?.now_us() - t0 < ms * 1000 && !screen.quit_requested() {
        for (t, f) in c.wait(every_ms.min(100)) {
            let d = f.data();
            if let Some(h) = HandHealth::decode(d).filter(|_| f.id() == tpdo_cob_id(2, node)) {
                faults = h.faults;
                battery_v = h.battery_mv() / 1000.0;
            } else if let Some(e) = myohand_master::emcy::Emcy::decode(f.id(), d).filter(|e| e.node == node) {
                screen.emcy((t - t0) as f64 / 1e6, format!("0x{:04X} {}", e.code, e.meaning()))?;
            } else if let Some((s, grip_mode)) = tpdo1(node, t, &f) {
                mode = grip_mode;
                if let Some(w) = file.as_mut() {
                    writeln!(
                        w,
                        "{:.3},{},{},{:.1},{:.1},{:.3},{},{:.3}",
                        (t - t0) as f64 / 1e6,
                        s.state,
                        mode,
                        s.aperture_mm,
                        s.force_n,
                        s.current_a,
                        faults,
                        battery_v
                    )?;
                }
                rows += 1;
                last = Some(s);
            }
        }
        let now = c.link()?.now_us() - t0;
        if let Some(s) = last.filter(|_| now >= next_print) {
            next_print = now + every_ms * 1000;
            screen.show(crate::dashboard::Snapshot {
                t_s: now as f64 / 1e6,
                state: crate::commands::state_name(s.state as i64).to_string(),
                mode: crate::commands::mode_name(mode as i64).to_string(),
                aperture_mm: s.aperture_mm,
                force_n: s.force_n,
                current_a: s.current_a,
                battery_v,
                faults: crate::commands::fault_names(faults as i64).into_iter().map(String::from).collect(),
            })?;
        }
    }
    Ok(rows)
}

/// The monitor's CSV file, with its header.
fn csv_file(csv: Option<&Path>) -> anyhow::Result<Option<std::fs::File>> {
    use std::io::Write;
    let Some(p) = csv else { return Ok(None) };
    let mut f = std::fs::File::create(p).map_err(|e| anyhow::anyhow!("cannot write {}: {e}", p.display()))?;
    writeln!(f, "t_s,state,grip_mode,aperture_mm,force_n,current_a,faults,battery_v")?;
    Ok(Some(f))
}

/// `monitor` through the gateway: the status object read by SDO every `every_ms` (the
/// gateway owns the bus; its own stream is `GET /api/events`).
fn monitor_by_sdo(c: &mut Client, ms: u64, every_ms: u64, csv: Option<&Path>) -> anyhow::Result<usize> {
    use std::io::Write;
    let mut file = csv_file(csv)?;
    let mut screen = crate::dashboard::Dashboard::new(c.node);
    let t0 = c.now_us();
    let mut rows = 0;
    while c.now_us() - t0 < ms * 1000 && !screen.quit_requested() {
        let s = crate::commands::status(c)?;
        let t = (c.now_us() - t0) as f64 / 1e6;
        let current_a = s.current_ma as f64 / 1000.0;
        if let Some(w) = file.as_mut() {
            writeln!(
                w,
                "{t:.3},{},{},{:.1},{:.1},{:.3},{},{:.3}",
                s.state,
                s.grip_mode,
                s.aperture_mm,
                s.force_n,
                current_a,
                s.faults.join("|"),
                s.battery_v
            )?;
        }
        rows += 1;
        screen.show(crate::dashboard::Snapshot {
            t_s: t,
            state: s.state.to_string(),
            mode: s.grip_mode.to_string(),
            aperture_mm: s.aperture_mm,
            force_n: s.force_n,
            current_a,
            battery_v: s.battery_v,
            faults: s.faults.iter().map(|f| f.to_string()).collect(),
        })?;
        c.wait(every_ms);
    }
    Ok(rows)
}
