//! The simulated patient driven live, from outside the simulation's thread: through a
//! [`Remote`] on a real-time hub, and through `myohand-sim --emg-stdin` over socketcand. The
//! oracle is the patient model's envelope (rest near 25 counts on the close site, 25 + 0.8 x
//! 800 = 665 at 80 % of a maximal contraction, 5 % noise, less what seconds of fatigue take:
//! 0.8 % a second), read back from the hand's 0x2002.

use std::io::{BufRead, BufReader, Write};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use myohand_bus::canbus::{CanBus, Hub};
use myohand_device::CanFrame;
use myohand_sim::patient::{Effort, Remote};
use myohand_sim::serve::{Background, Options};
use myohand_wire::sdo::{Address, SdoRequest, SdoResponse};

/// 0x2002:`sub` read by SDO (expedited) on `bus` from node 16.
fn emg<B: CanBus>(bus: &mut B, sub: u8) -> u16 {
    let at = Address::new(0x2002, sub);
    bus.send(&CanFrame::new(0x610, &SdoRequest::InitiateUpload { at }.encode()).unwrap()).unwrap();
    let end = Instant::now() + Duration::from_secs(2);
    while let Some(left) = end.checked_duration_since(Instant::now()) {
        let Ok(Some(r)) = bus.recv(left) else { continue };
        match r.frame().filter(|f| f.id() == 0x590).map(|f| SdoResponse::decode(f.data())) {
            Some(Ok(SdoResponse::UploadExpedited { at: a, data })) if a == at => {
                // u16 levels, an i16 command, u8 flags: little-endian, as wide as sent.
                return data.data().iter().rev().fold(0, |v, &b| v << 8 | b as u16);
            }
            Some(other) => panic!("0x2002:{sub}: {other:?}"),
            None => {}
        }
    }
    panic!("no answer for 0x2002:{sub}");
}

/// Reads the close channel until `ok` holds (the ramp and the tick take some ms), or panics.
fn close_level_until<B: CanBus>(bus: &mut B, what: &str, ok: impl Fn(u16) -> bool) -> u16 {
    let mut seen = vec![];
    for _ in 0..40 {
        let v = emg(bus, 1);
        if ok(v) {
            return v;
        }
        seen.push(v);
        std::thread::sleep(Duration::from_millis(25));
    }
    panic!("{what}: the close channel read {seen:?}");
}

#[test]
fn a_remote_drives_the_patient_of_a_hand_served_in_real_time() {
    let hub = Hub::new(1_000_000);
    let mut master = hub.port();
    let remote = Remote::default();
    let _hand = Background::on_bus(Options { patient: Some(remote.clone()), ..Options::hand(16, 77) }, hub.port());
    std::thread::sleep(Duration::from_millis(100));
    close_level_until(&mut master, "at rest", |v| (20..=30).contains(&v));
    assert!(emg(&mut master, 2) <= 25, "the open site at rest");

    remote.contract(Effort { close: 0.8, open: 0.0, ramp_ms: 0 }).unwrap();
    close_level_until(&mut master, "at 80 % of MVC", |v| (580..=700).contains(&v));
    assert!((0.79..=0.81).contains(&remote.observed().close), "{:?}", remote.observed());
    // The command it gives closes (+, per mille), and the flags say the close site is active.
    assert!((emg(&mut master, 3) as i16) > 0);
    assert_eq!(emg(&mut master, 4) & 0b001, 1);

    remote.lift_off(false, true);
    let open = (0..40)
        .map(|_| {
            std::thread::sleep(Duration::from_millis(10));
            emg(&mut master, 2)
        })
        .find(|&v| v == 1023);
    assert_eq!(open, Some(1023), "an electrode off the skin saturates its channel");
}

#[test]
fn myohand_sim_takes_the_patients_efforts_on_standard_input_and_refuses_bad_lines() {
    let mut sim = Command::new(env!("CARGO_BIN_EXE_myohand-sim"))
        .args(["--socketcand", "127.0.0.1:0", "--emg-stdin", "--seconds", "30"])
        .stdin(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stderr = BufReader::new(sim.stderr.take().unwrap());
    let mut line = String::new();
    stderr.read_line(&mut line).unwrap();
    let addr = line.split("socketcand on ").nth(1).and_then(|r| r.split_whitespace().next()).expect(&line);
    let mut bus = myohand_bus::socketcand::Client::connect(addr, "vcan0").unwrap();
    close_level_until(&mut bus, "at rest", |v| (20..=30).contains(&v));

    let mut stdin = sim.stdin.take().unwrap();
    writeln!(stdin, "1.4,0").unwrap();
    line.clear();
    stderr.read_line(&mut line).unwrap();
    assert!(line.contains("fractions of a maximal contraction, 0 to 1"), "{line}");
    assert!((20..=30).contains(&emg(&mut bus, 1)), "a refused line changes nothing");

    writeln!(stdin, "0.8,0,100").unwrap();
    close_level_until(&mut bus, "at 80 % of MVC", |v| (580..=700).contains(&v));
    writeln!(stdin, "rest").unwrap();
    close_level_until(&mut bus, "at rest again", |v| (20..=30).contains(&v));
    sim.kill().unwrap();
    sim.wait().unwrap();
}
