//! `myohand demo`: a guided tour on the simulated hand.

use std::path::Path;

use anyhow::Context;
use myohand_master::emcy::Emcy;
use myohand_od::pdo::{rpdo1_cob_id, GripCommand};
use myohand_od::table::command;
use myohand_sim::plant::Object;
use myohand_wire::nmt::{NmtCommand, NmtFrame};
use myohand_wire::CanFrame;

use crate::client::Client;
use crate::commands;
use crate::link::SimLink;

struct Tour {
    c: Client,
    emcys: Vec<(u64, Emcy)>,
    t0: u64,
}

impl Tour {
    fn hand(&mut self) -> &mut myohand_sim::hand::SimHand<myohand_device::RamNvm> {
        self.c
            .link()
            .expect("the demo makes its own simulated link")
            .sim_hand()
            .expect("the demo runs on the built-in simulated hand")
    }

    fn collect(&mut self, frames: Vec<(u64, CanFrame)>) {
        for (t, f) in frames {
            if let Some(e) = Emcy::decode(f.id(), f.data()) {
                println!("  EMCY at {:.2} s: 0x{:04X} {}", (t - self.t0) as f64 / 1e6, e.code, e.meaning());
                self.emcys.push((t, e));
            }
        }
    }

    fn stream(&mut self, code: u8, speed: u16, force_dn: u16, ms: u64) {
        let cmd = GripCommand { code, speed_permille: speed, aperture_dmm: 0, force_dn };
        let frame = CanFrame::new(rpdo1_cob_id(self.c.node), &cmd.encode()).expect("RPDO1");
        let mut left = ms;
        while left > 0 {
            self.c.link().expect("the demo makes its own simulated link").send(frame);
            let step = left.min(100);
            let got = self.c.wait(step);
            self.collect(got);
            left -= step;
        }
    }

    fn idle(&mut self, ms: u64) {
        let got = self.c.wait(ms);
        self.collect(got);
    }

    fn show(&mut self) -> anyhow::Result<()> {
        print!("{}", commands::status(&mut self.c)?);
        Ok(())
    }
}

/// The tour.
pub fn run(node: u8, out: &Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let link = SimLink::new(node);
    let mut t = Tour { c: Client::new(Box::new(link), node), emcys: Vec::new(), t0: 0 };
    t.t0 = t.c.link()?.now_us();
    t.hand().trace = Some(Vec::new());
    println!("== The simulated hand boots (node {node}); this tool is the master (node 1).");
    print!("{}", commands::info(&mut t.c)?);
    t.c.link()?.send(NmtFrame::new(NmtCommand::StartRemoteNode, node).to_frame());
    t.idle(10);

    println!("\n== Closing time: fully open, then close at full speed to contact (the paper: under 0.4 s)");
    let ct = crate::bench::closing_time(&mut t.c)?;
    println!(
        "  {:.3} s from {:.0} mm (a bus command reaches full speed within 100 ms; grip.accel smooths EMG only)",
        ct.closing_time_s, ct.from_aperture_mm
    );
    t.stream(command::OPEN, 1000, 0, 1200);

    println!("\n== Opposed (tripod) grip on a soft ball (70 mm, 3 N/mm) at a target force of 25 N");
    t.hand().plant.set_object(Some(Object::soft(70.0, 3.0)));
    t.stream(command::FORCE, 1000, 250, 1200);
    t.show()?;
    let true_force = t.hand().plant.grip_force_n;
    println!("  (the simulated object feels {true_force:.1} N; the motor is off, the worm gear holds)");

    println!("\n== Release");
    t.stream(command::RELEASE, 1000, 0, 900);
    t.hand().plant.set_object(None);
    t.show()?;

    println!("\n== The user turns the thumb to lateral; key grip on a key (12 mm with its head) at 20 N");
    t.hand().plant.move_thumb(90.0);
    t.idle(400);
    t.hand().plant.set_object(Some(Object::soft(12.0, 10.0)));
    t.stream(command::FORCE, 1000, 200, 1500);
    t.show()?;
    println!("  (the key feels {:.1} N)", t.hand().plant.grip_force_n);
    t.stream(command::RELEASE, 1000, 0, 1200);

    println!("\n== Squeezing harder in lateral: the glove and the grip force push the thumb out of its detent");
    println!("   (the paper's user saw it snap back to opposed); the hand detects it and stops");
    // The prosthetist allows a stronger key grip (45 N): past about 27 N the detent gives.
    use myohand_master::od_client::Sdo;
    let lateral = myohand_od::by_name("grip.max-force.lateral").expect("entry");
    t.c.unlock(myohand_od::table::FACTORY_KEY)?;
    t.c.write(&lateral, 450)?;
    t.hand().plant.set_object(Some(Object::soft(12.0, 100.0))); // the key's metal, no head
    t.stream(command::CLOSE, 1000, 0, 1500);
    t.show()?;
    t.stream(command::RELEASE, 1000, 0, 1200);
    t.c.write(&lateral, 300)?;
    t.hand().plant.set_object(None);
    t.hand().plant.move_thumb(0.0);
    t.idle(400);

    println!("\n== A fault: the master stops sending commands while the hand closes");
    t.stream(command::CLOSE, 300, 0, 300);
    t.idle(600);
    t.show()?;
    println!("  (stopped and held 300 ms after the last command: grip.timeout)");

    println!("\n== Then the master's heartbeat stops too: the hand reports it lost");
    t.c.link()?.set_heartbeat(None);
    t.idle(800);
    t.show()?;

    println!("\n== The master comes back and sends a fresh command: the hand opens again");
    t.c.link()?.set_heartbeat(Some(100));
    t.idle(300);
    t.c.link()?.send(NmtFrame::new(NmtCommand::StartRemoteNode, node).to_frame());
    t.stream(command::OPEN, 1000, 0, 1200);
    t.show()?;

    // Plots of the whole tour.
    let trace = t.hand().trace.take().unwrap_or_default();
    let t0 = trace.first().map(|p| p.t_us).unwrap_or(0);
    let aperture: Vec<(f64, f64)> = trace.iter().map(|p| ((p.t_us - t0) as f64 / 1e6, p.aperture_mm)).collect();
    let force: Vec<(f64, f64)> = trace.iter().map(|p| ((p.t_us - t0) as f64 / 1e6, p.force_n)).collect();
    let current: Vec<(f64, f64)> = trace.iter().map(|p| ((p.t_us - t0) as f64 / 1e6, p.current_a * 10.0)).collect();
    crate::plot::register_font()?;
    let mut files = crate::plot::lines(
        out,
        "demo_tour",
        "The demo tour on the simulated hand",
        "time (s)",
        "aperture (mm), force (N), current (0.1 A)",
        &[
            ("aperture (mm)".into(), aperture),
            ("grip force (N)".into(), force),
            ("motor current (0.1 A)".into(), current),
        ],
    )?;
    files.extend(crate::kinematics::plots(out)?);
    println!("\n== Plots");
    for f in files {
        println!("  {}", f.display());
    }
    println!(
        "\n{} EMCY messages seen; every step above ran on the real firmware and the simulated mechanics.",
        t.emcys.len()
    );
    Ok(())
}
