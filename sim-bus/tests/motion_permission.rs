//! Issue 30, item 3: the motion-permission table of docs/safety.md, cell by cell, on the
//! whole simulated hand (firmware and plant on the virtual bus). The oracle is the plant:
//! whether its fingers (their true aperture) closed, opened or stayed, not the hand's flags.
//! And a reset of either kind stops the motor first: nothing is written to the memory while
//! the plant's motor is driven.

mod rig;

use myohand_od::table::command as cmd;
use myohand_sim::plant::{Sensor, SensorFault};
use rig::{Rig, HAND};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Row {
    Operational,
    PreOperational,
    Stopped,
    MasterLost,
    /// A protective fault (the temperature sensor open): closing forbidden, release allowed.
    Fault,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Source {
    Rpdo,
    Sdo,
    Emg,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Moved {
    Closed,
    Opened,
    Still,
}

/// The table as docs/safety.md states it: what the plant does for a close and an open.
fn expected(row: Row, source: Source) -> (Moved, Moved) {
    use Moved::*;
    match (row, source) {
        (Row::Operational, _) => (Closed, Opened),
        // CiA 301: no PDO in pre-operational or stopped; the master lost takes the hand to
        // pre-operational (0x1029:1 = 0).
        (Row::PreOperational | Row::MasterLost | Row::Stopped, Source::Rpdo) => (Still, Still),
        (Row::PreOperational | Row::MasterLost, Source::Sdo | Source::Emg) => (Still, Opened),
        (Row::Stopped, _) => (Still, Still),
        (Row::Fault, _) => (Still, Opened),
    }
}

/// A frame to the hand with no answer awaited (an SDO in stopped gets none).
fn sdo_command(r: &mut Rig, code: u8) {
    use myohand_wire::sdo::{Address, Download, Expedited, SdoRequest};
    let req = SdoRequest::InitiateDownload {
        at: Address::new(0x2000, 1),
        download: Download::Expedited(Expedited::sized(&[code]).unwrap()),
    };
    r.send(0x600 + HAND as u16, &req.encode());
}

/// A hand commanded by `source`, started, brought to a middle aperture and at rest there,
/// by that source (a master that commands by SDO never streams RPDOs, whose event timer
/// would halt the hand when the stream stops).
fn prepared(source: Source) -> Rig {
    let mut r = Rig::new();
    r.unlock();
    if source == Source::Emg {
        r.sdo_write(0x2200, 1, &[1]).unwrap();
    }
    if source == Source::Sdo {
        r.sdo_write(0x2000, 2, &300u16.to_le_bytes()).unwrap(); // the speed, 30 %
    }
    r.start();
    for _ in 0..200 {
        if r.aperture_mm() < 60.0 {
            break;
        }
        match source {
            Source::Emg => {
                r.hand().plant.emg = (700, 25);
                r.run_ms(10);
            }
            Source::Sdo => {
                r.sdo_write(0x2000, 1, &[cmd::CLOSE]).unwrap();
                r.run_ms(10);
            }
            Source::Rpdo => r.stream(cmd::CLOSE, 500, 0, 0, 10),
        }
    }
    match source {
        Source::Emg => {
            r.hand().plant.emg = (25, 25);
            r.run_ms(300);
        }
        Source::Sdo => {
            r.sdo_write(0x2000, 1, &[cmd::STOP]).unwrap();
            r.run_ms(300);
        }
        Source::Rpdo => r.stream(cmd::STOP, 0, 0, 0, 300),
    }
    let a = r.aperture_mm();
    assert!((30.0..70.0).contains(&a), "{source:?}: prepared at {a:.1} mm");
    r
}

fn enter(r: &mut Rig, row: Row) {
    match row {
        Row::Operational => {}
        Row::PreOperational => r.send(0, &[0x80, HAND]),
        Row::Stopped => r.send(0, &[0x02, HAND]),
        Row::MasterLost => {
            r.master().heartbeat_us = None;
            r.run_ms(700); // the hand watches the master at 500 ms
        }
        Row::Fault => r.hand().plant.set_sensor_fault(Sensor::Temperature, Some(SensorFault::Open)),
    }
    r.run_ms(50);
}

/// The command for 500 ms from `source` (repeated every 100 ms, as a master or a patient
/// keeps it up), and what the plant's fingers did.
fn try_move(r: &mut Rig, source: Source, close: bool) -> (Moved, f64, f64) {
    let before = r.aperture_mm();
    let code = if close { cmd::CLOSE } else { cmd::OPEN };
    for _ in 0..5 {
        match source {
            Source::Rpdo => r.command(code, 1000, 0, 0),
            Source::Sdo => sdo_command(r, code),
            Source::Emg => r.hand().plant.emg = if close { (800, 25) } else { (25, 800) },
        }
        r.run_ms(100);
    }
    let after = r.aperture_mm();
    let moved = if after < before - 2.0 {
        Moved::Closed
    } else if after > before + 2.0 {
        Moved::Opened
    } else {
        Moved::Still
    };
    (moved, before, after)
}

#[test]
fn every_cell_of_the_motion_permission_table_on_the_plant() {
    let mut wrong = vec![];
    for row in [Row::Operational, Row::PreOperational, Row::Stopped, Row::MasterLost, Row::Fault] {
        for source in [Source::Rpdo, Source::Sdo, Source::Emg] {
            let (want_close, want_open) = expected(row, source);
            for (close, want) in [(true, want_close), (false, want_open)] {
                let mut r = prepared(source);
                enter(&mut r, row);
                let (got, before, after) = try_move(&mut r, source, close);
                let what = if close { "close" } else { "open" };
                println!("{row:?} / {source:?} / {what}: {got:?} ({before:.1} -> {after:.1} mm)");
                if got != want {
                    wrong.push(format!("{row:?} / {source:?} / {what}: {got:?}, the table says {want:?} ({before:.1} -> {after:.1} mm)"));
                }
            }
        }
    }
    assert!(wrong.is_empty(), "cells the plant disagrees with:\n{}", wrong.join("\n"));
}

/// A reset of either kind while the motor closes: the plant's motor is braked within a few
/// ticks, and every write to the memory (the reset commits what is staged) happens with the
/// plant's motor not driven.
#[test]
fn a_reset_stops_the_motor_before_anything_is_written() {
    for reset in [0x81u8, 0x82] {
        let mut r = Rig::new();
        r.unlock();
        r.start();
        // Something staged that the reset must commit: a setting and the store command
        // (committed only while the motor is idle, so it waits while the hand closes).
        r.stream(cmd::CLOSE, 300, 0, 0, 100);
        r.sdo_write(0x2100, 1, &350u16.to_le_bytes()).unwrap();
        r.sdo_write(0x1010, 1, &myohand_od::table::STORE_SIGNATURE.to_le_bytes()).unwrap();
        r.command(cmd::CLOSE, 300, 0, 0);
        r.run_ms(20);
        assert!(r.hand().drive.duty_permille > 0, "closing when the reset comes");
        let ops_before = r.hand().node.storage().device.ops;
        r.send(0, &[reset, HAND]);
        let (mut driven_writes, mut stopped_after_ms, mut wrote) = (0, None, false);
        for ms in 0..200 {
            let ops = r.hand().node.storage().device.ops;
            r.run_ms(1);
            let driven = r.hand().drive.duty_permille != 0 || r.hand().plant.motor_rad_s.abs() > 1.0;
            let ops_now = r.hand().node.storage().device.ops;
            if ops_now != ops {
                wrote = true;
                if driven {
                    driven_writes += 1;
                }
            }
            if stopped_after_ms.is_none() && r.hand().drive.duty_permille == 0 {
                stopped_after_ms = Some(ms);
            }
        }
        let stopped = stopped_after_ms.expect("the motor stopped");
        assert!(stopped <= 2, "reset 0x{reset:02X}: the drive stopped {stopped} ms after the reset");
        assert!(
            wrote && r.hand().node.storage().device.ops > ops_before,
            "reset 0x{reset:02X}: the staged store committed"
        );
        assert_eq!(driven_writes, 0, "reset 0x{reset:02X}: memory written while the motor was driven");
        assert_eq!(r.hand().node.of::<0x2100, 1>(), 350, "reset 0x{reset:02X}: the stored setting kept");
    }
}
