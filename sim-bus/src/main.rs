//! `myohand-sim`: the simulated hand (the real firmware driving the simulated mechanics) on a
//! virtual bus in real time, served over socketcand: python-can (`interface="socketcand"`),
//! python-canopen and `myohand --socketcand` talk to it on a machine without CAN.
//! Ctrl-C stops cleanly; with `--nvm FILE` stored parameters survive restarts.
#![deny(unsafe_code)]

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use anyhow::Context;
use clap::Parser;
use myohand_device::{NvmDevice, RamNvm};
use myohand_sim::nvm_file::FileNvm;
use myohand_sim::plant::PlantParams;
use myohand_sim::serve;

#[derive(Parser)]
#[command(name = "myohand-sim", version, about = "A simulated myohand on a virtual CAN bus, in real time")]
struct Args {
    /// Node id of the hand (1-127, or 255: unconfigured, waiting for LSS).
    #[arg(long, default_value_t = 16)]
    node_id: u8,
    /// Serve the simulated bus over socketcand here (port 0: any free port).
    #[arg(long, default_value = "127.0.0.1:29536")]
    socketcand: String,
    /// Put the hand on this SocketCAN interface instead (vcan0, can0): real SocketCAN.
    #[arg(long, value_name = "IFACE")]
    bus: Option<String>,
    /// Serve the hand over SLCAN, as a USB-CAN adapter with the hand behind it would:
    /// `pty` (a new pseudo-terminal; its path is printed: python-can's `slcan` interface, or
    /// `myohand --slcan PATH`, opens it) or a serial device (a null-modem line to the host).
    #[arg(long, value_name = "pty|DEVICE", conflicts_with = "bus")]
    slcan: Option<String>,
    /// Run the firmware itself on an emulated Cortex-M4F (qemu-system-arm, the PIL image
    /// `myohand-pil`) driving the simulated plant in lock-step, bridged to --slcan or --bus
    /// (the image: --pil-image, by default the release build's).
    #[arg(long)]
    pil: bool,
    /// The PIL image (ELF) for --pil.
    #[arg(long, value_name = "ELF", requires = "pil")]
    pil_image: Option<PathBuf>,
    /// The serial device's baud rate (--slcan DEVICE).
    #[arg(long, default_value_t = 115_200)]
    slcan_baud: u32,
    /// Non-volatile memory file: parameters stored with 0x1010 survive restarts.
    #[arg(long)]
    nvm: Option<PathBuf>,
    /// Serial number of this hand (0x1018:4).
    #[arg(long, default_value_t = 1)]
    serial: u32,
    /// Bus bit rate (bit/s).
    #[arg(long, default_value_t = 1_000_000)]
    bitrate: u32,
    /// A scripted scenario (TOML): objects, thumb, battery, a master's commands.
    #[arg(long, value_name = "FILE")]
    scenario: Option<PathBuf>,
    /// Run the scenario on the in-process bus (simulated time) and print its summary.
    #[arg(long, requires = "scenario")]
    in_process: bool,
    /// Print a scenario's summary as one JSON object (peak_true_force_n,
    /// peak_estimated_force_n, emcy, final_state, faults, max_force_setting_n, ...).
    #[arg(long, requires = "scenario")]
    json: bool,
    /// With --in-process: every control tick as CSV (time, aperture, true and estimated
    /// force, current, duty, state, faults) into this file.
    #[arg(long, value_name = "FILE", requires = "in_process")]
    trace: Option<PathBuf>,
    /// A simulated patient on the EMG inputs (two muscle sites with noise, crosstalk and
    /// fatigue), at rest; without one the inputs read 0.
    #[arg(long)]
    patient: bool,
    /// The patient's effort at the start: CLOSE,OPEN[,RAMP_MS], fractions of a maximal
    /// contraction (e.g. 0.6,0,200). Implies --patient.
    #[arg(long, value_name = "CLOSE,OPEN[,RAMP_MS]", value_parser = myohand_sim::patient::Effort::parse)]
    emg: Option<myohand_sim::patient::Effort>,
    /// Read the patient's efforts from standard input, a line each: CLOSE,OPEN[,RAMP_MS],
    /// `rest`, or `lift-off close|open|both|none`. Implies --patient.
    #[arg(long)]
    emg_stdin: bool,
    /// Stop after this many seconds (0: run until Ctrl-C).
    #[arg(long, default_value_t = 0)]
    seconds: u64,
}

fn main() -> std::process::ExitCode {
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("myohand-sim: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run() -> anyhow::Result<()> {
    let args = Args::parse();
    let scenario = match &args.scenario {
        Some(p) => {
            let text = std::fs::read_to_string(p).with_context(|| format!("cannot read {}", p.display()))?;
            Some(myohand_sim::scenario::Scenario::parse(&text).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?)
        }
        None => None,
    };
    if let (Some(s), true) = (&scenario, args.in_process) {
        let (summary, trace) = myohand_sim::scenario::run_in_process_traced(s);
        if let Some(path) = &args.trace {
            write_trace(path, &trace).with_context(|| format!("writing {}", path.display()))?;
        }
        print_summary(&summary, args.json)?;
        return Ok(());
    }
    if scenario.is_some() && args.bus.is_none() {
        anyhow::bail!("a scenario runs --in-process or on --bus IFACE");
    }
    if !(1..=127).contains(&args.node_id) && args.node_id != 0xFF {
        anyhow::bail!("--node-id must be 1-127 (or 255 for an unconfigured hand), not {}", args.node_id);
    }
    match &args.nvm {
        Some(p) => go(&args, scenario.as_ref(), FileNvm::open(p).with_context(|| format!("opening {}", p.display()))?),
        None => go(&args, scenario.as_ref(), RamNvm::default()),
    }
}

fn write_trace(path: &std::path::Path, trace: &[myohand_sim::hand::TracePoint]) -> std::io::Result<()> {
    use std::io::Write;
    let mut w = std::io::BufWriter::new(std::fs::File::create(path)?);
    writeln!(w, "t_ms,aperture_mm,true_force_n,estimated_force_n,current_a,duty_permille,state,faults")?;
    for p in trace {
        writeln!(
            w,
            "{:.3},{:.2},{:.3},{:.1},{:.3},{},{},0x{:X}",
            p.t_us as f64 / 1000.0,
            p.aperture_mm,
            p.force_n,
            p.estimated_force_n,
            p.current_a,
            p.duty_permille,
            p.state,
            p.faults
        )?;
    }
    w.flush()
}

/// --pil: the firmware on the emulated target, bridged to --slcan or --bus.
fn serve_pil(args: &Args, image: &std::path::Path, plant: PlantParams, stop: Arc<AtomicBool>) -> anyhow::Result<()> {
    use myohand_bus::slcan::AdapterBus;
    let mut hand = myohand_sim::pil::PilHand::start(image, plant, args.serial as u64)?;
    let served = match (&args.slcan, &args.bus) {
        (Some(spec), _) => {
            let bus = if spec == "pty" { AdapterBus::pty() } else { AdapterBus::serial(spec, args.slcan_baud) }
                .with_context(|| format!("opening SLCAN {spec}"))?;
            let path = bus.slave_path.clone().unwrap_or_else(|| spec.clone());
            eprintln!(
                "myohand-sim: the firmware on an emulated Cortex-M4F ({}), node 16, behind an SLCAN adapter on {path} (python-can: interface='slcan', channel='{path}'; myohand --slcan {path})",
                image.display()
            );
            serve::run_pil(&mut hand, bus, stop)?
        }
        (None, Some(iface)) => {
            let bus = myohand_bus::canbus::Reconnecting::open(iface)
                .with_context(|| format!("SocketCAN {iface} (is it up?)"))?;
            eprintln!(
                "myohand-sim: the firmware on an emulated Cortex-M4F ({}), node 16, on SocketCAN {iface}",
                image.display()
            );
            serve::run_pil(&mut hand, bus, stop)?
        }
        (None, None) => anyhow::bail!("--pil serves on --slcan pty|DEVICE or --bus IFACE"),
    };
    eprintln!("myohand-sim: stopped ({} frames; target boots {:?})", served.frames, hand.boots);
    Ok(())
}

/// The simulated patient of --patient, --emg and --emg-stdin, if any.
fn patient(args: &Args) -> anyhow::Result<Option<myohand_sim::patient::Remote>> {
    use myohand_sim::patient::{Command, Remote};
    if !(args.patient || args.emg.is_some() || args.emg_stdin) {
        return Ok(None);
    }
    let remote = Remote::default();
    if let Some(e) = args.emg {
        remote.contract(e)?;
    }
    if args.emg_stdin {
        let r = remote.clone();
        std::thread::spawn(move || {
            for line in std::io::stdin().lines().map_while(Result::ok) {
                if line.trim().is_empty() {
                    continue;
                }
                // A bad line is refused in words and changes nothing; the patient goes on.
                match Command::parse(&line).and_then(|c| r.send(c).map_err(|e| e.to_string())) {
                    Ok(()) => eprintln!("myohand-sim: patient: {}", line.trim()),
                    Err(e) => eprintln!("myohand-sim: patient: {e}"),
                }
            }
        });
    }
    Ok(Some(remote))
}

/// A scenario's outcome: one JSON object, or lines for a person.
fn print_summary(s: &myohand_sim::scenario::Summary, json: bool) -> anyhow::Result<()> {
    if json {
        println!("{}", serde_json::to_string(s)?);
        return Ok(());
    }
    let faults: Vec<&str> = (0..myohand_od::table::fault::NAMES.len())
        .filter(|b| s.faults & (1 << b) != 0)
        .map(|b| myohand_od::table::fault::NAMES[b])
        .collect();
    let o = &s.observed;
    println!("final state      {}", s.final_state);
    println!("faults           {}", if faults.is_empty() { "none".to_string() } else { faults.join(", ") });
    println!("aperture         {:.1} mm", s.aperture_mm);
    println!("force            {:.1} N reported", s.force_n);
    println!(
        "peak force       {:.1} N true, {:.1} N estimated (tuned maximum {:.1} N: {:.2}x)",
        o.peak_true_force_n,
        o.peak_estimated_force_n,
        o.max_force_setting_n,
        if o.max_force_setting_n > 0.0 { o.peak_true_force_n / o.max_force_setting_n } else { f64::NAN }
    );
    let codes: Vec<String> = o.emcy.iter().map(|c| format!("0x{c:04X}")).collect();
    println!("EMCY             {}", if codes.is_empty() { "none".to_string() } else { codes.join(" ") });
    println!("grip cycles      {}", s.grip_cycles);
    Ok(())
}

fn go<D: NvmDevice + 'static>(
    args: &Args,
    scenario: Option<&myohand_sim::scenario::Scenario>,
    nvm: D,
) -> anyhow::Result<()> {
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    ctrlc::set_handler(move || s.store(true, Ordering::SeqCst)).context("installing the Ctrl-C handler")?;
    if args.seconds > 0 {
        let s = stop.clone();
        let secs = args.seconds;
        std::thread::spawn(move || {
            std::thread::sleep(std::time::Duration::from_secs(secs));
            s.store(true, Ordering::SeqCst);
        });
    }
    let opts = serve::Options {
        plant: scenario.map_or_else(PlantParams::default, |s| s.plant_params()),
        bitrate: args.bitrate,
        patient: patient(args)?,
        ..serve::Options::hand(args.node_id, args.serial)
    };
    if let (Some(iface), Some(s)) = (&args.bus, scenario) {
        let (_, summary) = serve::run_socketcan_scenario(&opts, nvm, iface, stop, Some(s))?;
        let summary = summary.context("the scenario's summary")?;
        return print_summary(&summary, args.json);
    }
    if args.pil {
        let image = args.pil_image.clone().unwrap_or_else(myohand_sim::pil::default_image);
        return serve_pil(args, &image, opts.plant, stop);
    }
    if let Some(spec) = &args.slcan {
        use myohand_bus::slcan::AdapterBus;
        let bus = if spec == "pty" { AdapterBus::pty() } else { AdapterBus::serial(spec, args.slcan_baud) }
            .with_context(|| format!("opening SLCAN {spec}"))?;
        let path = bus.slave_path.clone().unwrap_or_else(|| spec.clone());
        eprintln!(
            "myohand-sim: hand node {} behind an SLCAN adapter on {path} (python-can: interface='slcan', channel='{path}'; myohand --slcan {path})",
            args.node_id
        );
        let (served, _) =
            serve::run_on_bus(&opts, nvm, bus, None::<(AdapterBus, &myohand_sim::scenario::Scenario)>, stop)?;
        eprintln!("myohand-sim: stopped ({} frames over SLCAN)", served.frames);
        return Ok(());
    }
    if let Some(iface) = &args.bus {
        eprintln!("myohand-sim: hand node {} on SocketCAN {iface}", args.node_id);
        let served = serve::run_socketcan(&opts, nvm, iface, stop).with_context(|| {
            format!("SocketCAN {iface} (is it up? `ip link add dev {iface} type vcan; ip link set up {iface}`)")
        })?;
        eprintln!("myohand-sim: stopped ({} frames through {iface})", served.frames);
        return Ok(());
    }
    let listener = serve::bind(&args.socketcand).with_context(|| format!("cannot listen on {}", args.socketcand))?;
    eprintln!(
        "myohand-sim: hand node {} on a {} kbit/s virtual bus; socketcand on {} (python-can: interface='socketcand', host, port, channel='vcan0')",
        args.node_id,
        args.bitrate / 1000,
        serve::local_addr(&listener)?
    );
    let served = serve::run(&opts, nvm, listener, stop)?;
    eprintln!("myohand-sim: stopped ({} frames on the bus, load {:.2} %)", served.frames, served.load * 100.0);
    Ok(())
}
