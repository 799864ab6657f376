//! `myohand`: the prosthetist's command-line tool. See `myohand --help`.
//!
//! A command talks to the hand through `client::Client`: over a bus link (SocketCAN,
//! socketcand, or the built-in simulated hand, `link.rs`) with the
//! master library's SDO client, or through a gateway's CiA 309-3 (`myohand_master::
//! cia309_client`). Its result is a typed struct (`report.rs`) printed as text or `--json`.
//!
//! Exit codes: 0 success; 1 an error (the message says what happened and what to do);
//! 2 a usage error (clap).
#![deny(unsafe_code)]

use std::path::PathBuf;

use anyhow::Context;
use clap::{Parser, Subcommand};
use client::Sdo;

mod bench;
mod client;
mod commands;
mod dashboard;
mod demo;
mod dictionary;
mod fit;
mod kinematics;
mod link;
mod log;
mod plot;
mod profile;
mod report;

#[derive(Parser)]
#[command(name = "myohand", version, about = "Tune, test and inspect a myohand prosthetic hand over CANopen")]
struct Cli {
    /// Node id of the hand.
    #[arg(long, global = true, default_value_t = 16, value_parser = clap::value_parser!(u8).range(1..=127))]
    node: u8,
    /// Talk to the built-in simulated hand on an in-process bus (the default).
    #[arg(long, global = true)]
    sim: bool,
    /// Talk over socketcand (HOST:PORT), e.g. to `myohand-sim --socketcand 127.0.0.1:29536`.
    #[arg(long, global = true, value_name = "HOST:PORT", conflicts_with = "sim")]
    socketcand: Option<String>,
    /// Talk on a SocketCAN interface (vcan0, can0) directly.
    #[arg(long, global = true, value_name = "IFACE", conflicts_with_all = ["sim", "socketcand"])]
    bus: Option<String>,
    /// Talk through a USB-CAN adapter speaking SLCAN (CANable, USBtin, CANUSB): its serial
    /// device (/dev/ttyACM0), a pty (`myohand-sim --slcan pty` prints one), or tcp:HOST:PORT.
    #[arg(long, global = true, value_name = "PORT", conflicts_with_all = ["sim", "socketcand", "bus"])]
    slcan: Option<String>,
    /// The SLCAN serial line's baud rate (a USB adapter ignores it).
    #[arg(long, global = true, default_value_t = 115_200)]
    slcan_baud: u32,
    /// Talk through `myohand-gateway` (its CiA 309-3 port, HOST:PORT): SDO and NMT, the
    /// gateway keeps the bus.
    #[arg(long, global = true, value_name = "HOST:PORT", conflicts_with_all = ["sim", "socketcand", "bus", "slcan"])]
    gateway: Option<String>,
    /// The gateway's token; or MYOHAND_GATEWAY_TOKEN. Without either, the one a gateway on
    /// this machine made for this user at its start (its token file, for the port given).
    #[arg(long, global = true, env = "MYOHAND_GATEWAY_TOKEN", hide_env_values = true)]
    token: Option<String>,
    /// The access key, from a file (else MYOHAND_KEY, else a prompt on a terminal).
    #[arg(long, global = true, value_name = "FILE")]
    key_file: Option<PathBuf>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// The hand's identity, firmware, state, grip mode, faults and usage statistics.
    Info {
        #[arg(long)]
        json: bool,
    },
    /// Every entry of the hand (or a group) with value, default, limits and unit.
    Params {
        group: Option<String>,
        #[arg(long)]
        json: bool,
    },
    /// One entry, by its CLI name (e.g. `grip.max-force.opposed`).
    Get {
        name: String,
        #[arg(long)]
        json: bool,
    },
    /// Writes an entry with its unit (`set grip.max-force.opposed 45N`, `set grip.timeout 300ms`).
    Set {
        name: String,
        value: String,
        #[arg(long)]
        json: bool,
    },
    /// Nodes on the bus: identity, state, and whether the EDS of the hand describes them.
    Scan {
        /// Highest node id to try (1..=127).
        #[arg(long, default_value_t = 127, value_parser = clap::value_parser!(u8).range(1..=127))]
        up_to: u8,
        #[arg(long)]
        json: bool,
    },
    /// Enters the access key (from --key-file, MYOHAND_KEY or a prompt).
    Unlock,
    /// Restores the factory defaults (0x1011, "load"; needs the access key); they take effect
    /// at the next reset.
    RestoreDefaults {
        /// Do not ask for confirmation.
        #[arg(long)]
        yes: bool,
    },
    /// Live status from the hand's TPDOs: state, grip mode, aperture, force, current, faults.
    Monitor {
        /// How long (e.g. 10s, 1min).
        #[arg(long, default_value = "10s")]
        duration: String,
        /// Print (or refresh) every.
        #[arg(long, default_value = "200ms")]
        every: String,
        /// Record every sample in a CSV file.
        #[arg(long, value_name = "FILE")]
        csv: Option<PathBuf>,
    },
    /// Measures the hand: `closing-time` (open, then close at full speed) or `grip-force`.
    Test {
        #[command(subcommand)]
        which: TestCommand,
    },
    /// Prints a shell completion script (bash, zsh, fish, elvish, powershell).
    Completions { shell: clap_complete::Shell },
    /// Stores the parameters in the hand's memory (0x1010, "save"; needs the access key).
    Store,
    /// Moves the hand: open, close, stop, release, aperture 50mm, force 30N.
    Grip {
        action: String,
        value: Option<String>,
        /// Speed, per cent or per mille of the maximum.
        #[arg(long, default_value = "100%")]
        speed: String,
        /// How long the command is streamed (a master sends it every 100 ms).
        #[arg(long, default_value = "1500ms")]
        duration: String,
        #[arg(long)]
        json: bool,
    },
    /// A guided tour on the simulated hand: both grips, a grip at force, a fault and its
    /// recovery; writes plots into a folder.
    Demo {
        #[arg(long, default_value = "myohand-demo")]
        out: PathBuf,
    },
    /// EMG fitting, full screen: both channels live with their thresholds (keys move them,
    /// each change written), the guided calibration (`c`), training (`t`), saved into the
    /// patient's profile. In a pipe: a line per sample; `--calibrate` or `--train` run
    /// without keys (`--yes` writes the proposal).
    Fit {
        /// Run the guided calibration at once.
        #[arg(long, conflicts_with = "train")]
        calibrate: bool,
        /// Run the training on this site (close or open) at once.
        #[arg(long, value_name = "SITE", value_parser = parse_site)]
        train: Option<myohand_master::fitting::Site>,
        /// Arm positions to calibrate in (2 or 3).
        #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u8).range(2..=3))]
        positions: u8,
        /// The rest at the start of each position (the noise floor).
        #[arg(long, default_value = "5s")]
        rest: String,
        /// Each contraction (and the relaxation after it).
        #[arg(long, default_value = "2s")]
        contraction: String,
        /// The training's target, a share of the span from dead zone to full scale.
        #[arg(long, default_value = "50%")]
        target: String,
        /// The training's length.
        #[arg(long, default_value = "20s")]
        train_for: String,
        /// Write the calibration's proposal without asking.
        #[arg(long)]
        yes: bool,
        /// Save the hand's profile with the fitting record here (TOML).
        #[arg(long, value_name = "FILE")]
        profile: Option<PathBuf>,
        /// In a pipe, without --calibrate or --train: how long the live view runs.
        #[arg(long, default_value = "10s")]
        duration: String,
        #[arg(long)]
        json: bool,
    },
    /// Patient profiles: export, diff, import (validated, confirmed, all or nothing, stored).
    Profile {
        #[command(subcommand)]
        action: ProfileCommand,
    },
    /// Bus logs in can-utils' candump format: record, replay, check.
    Log {
        #[command(subcommand)]
        action: LogCommand,
    },
    /// What the object dictionary declares: every entry with default, limits and unit.
    Dictionary {
        /// Only this group or entry (e.g. `grip`, `stall.ratio`).
        group: Option<String>,
        #[arg(long)]
        json: bool,
    },
    /// Writes the CiA 306 EDS file of the hand (stdout by default).
    Eds {
        #[arg(short, long)]
        output: Option<PathBuf>,
    },
    /// The mechanism: the tridigital reference, the cable hand, the axis optimiser, plots.
    Kinematics {
        #[command(subcommand)]
        which: Option<KinematicsCommand>,
        /// Write the plots (SVG and PNG) into this folder.
        #[arg(long, value_name = "DIR")]
        plots: Option<PathBuf>,
        #[arg(long, global = true)]
        json: bool,
    },
    /// Writes the Markdown reference of the dictionary (stdout by default).
    Objects {
        #[arg(short, long)]
        output: Option<PathBuf>,
    },
}

#[derive(Subcommand)]
enum TestCommand {
    /// Opens fully, closes at full speed, reports the time and compares it with the paper's < 0.4 s.
    ClosingTime {
        #[arg(long)]
        json: bool,
    },
    /// Grips a force gauge at full force: force and current along the stroke, and a plot.
    GripForce {
        /// Write the plot (SVG and PNG) here.
        #[arg(long, value_name = "DIR")]
        plot: Option<PathBuf>,
        #[arg(long)]
        json: bool,
    },
}

#[derive(Subcommand)]
enum LogCommand {
    /// Records the bus for a while (starting the hand first with --start) into FILE.
    Record {
        file: PathBuf,
        #[arg(long, default_value = "2s")]
        duration: String,
        /// Send NMT start first (the hand then streams its TPDOs).
        #[arg(long)]
        start: bool,
    },
    /// Sends the frames of FILE with their timing (from candump -l, or `log record`).
    Replay {
        file: PathBuf,
        /// Replay faster (2.0) or slower (0.5).
        #[arg(long, default_value_t = 1.0)]
        speed: f64,
    },
    /// Parses FILE and summarises it (frames, duration, frames per identifier).
    Check {
        file: PathBuf,
        #[arg(long)]
        json: bool,
    },
}

#[derive(Subcommand)]
enum ProfileCommand {
    /// Writes the hand's settings to FILE (TOML, or a CiA 306 DCF for *.dcf; written atomically).
    Export {
        file: PathBuf,
        /// A note kept in the profile (patient, fitting, date).
        #[arg(long, default_value = "")]
        comment: String,
    },
    /// Shows what importing FILE would change.
    Diff { file: PathBuf },
    /// Validates FILE, shows the changes, asks, writes all or nothing, stores, verifies.
    Import {
        file: PathBuf,
        /// Do not ask for confirmation.
        #[arg(long)]
        yes: bool,
    },
}

#[derive(Subcommand)]
enum KinematicsCommand {
    /// The tridigital four-bar of the paper's section 2.
    Tridigital,
    /// The cable hand with passive thumb retropulsion (sections 3 and 4).
    Cable {
        /// `opposed` or `lateral`.
        #[arg(long, default_value = "opposed")]
        grip: String,
    },
    /// Searches the retropulsion axis placement against the section 3 criteria.
    Optimize,
}

fn write_out(output: Option<PathBuf>, text: &str) -> anyhow::Result<()> {
    match output {
        Some(p) => std::fs::write(&p, text).with_context(|| format!("cannot write {}", p.display())),
        None => {
            print!("{text}");
            Ok(())
        }
    }
}

fn parse_site(s: &str) -> Result<myohand_master::fitting::Site, String> {
    match s {
        "close" => Ok(myohand_master::fitting::Site::Close),
        "open" => Ok(myohand_master::fitting::Site::Open),
        _ => Err(format!("\"{s}\": the site is close or open")),
    }
}

/// A share: `50%` or `0.5`, within 0..1.
fn parse_share(s: &str) -> anyhow::Result<f64> {
    let v = match s.strip_suffix('%') {
        Some(p) => p.trim().parse::<f64>().map(|x| x / 100.0),
        None => s.trim().parse::<f64>(),
    }
    .map_err(|_| anyhow::anyhow!("\"{s}\" is not a share (50% or 0.5)"))?;
    if !(0.0..=1.0).contains(&v) {
        anyhow::bail!("{s} is not a share between 0 and 100 %");
    }
    Ok(v)
}

/// The token a gateway on this machine wrote for this user, for the port of `addr`
/// (`HOST:PORT`): none when there is no such file.
fn gateway_token_file(addr: &str) -> anyhow::Result<Option<String>> {
    let Some(port) = addr.rsplit_once(':').and_then(|(_, p)| p.parse::<u16>().ok()) else { return Ok(None) };
    Ok(myohand_master::token_file::read(port)?)
}

fn connect(cli: &Cli) -> anyhow::Result<client::Client> {
    if let Some(addr) = &cli.gateway {
        let token = match &cli.token {
            Some(t) => Some(t.clone()),
            None => gateway_token_file(addr)?,
        };
        let ascii = myohand_master::cia309_client::AsciiClient::connect(addr, cli.node, token.as_deref())?;
        return Ok(client::Client::gateway(ascii));
    }
    let link: Box<dyn link::Link> = match (&cli.socketcand, &cli.bus, &cli.slcan) {
        (Some(addr), _, _) => Box::new(link::BusLink::socketcand(addr, "vcan0")?),
        (_, Some(iface), _) => Box::new(link::BusLink::socketcan(iface)?),
        (_, _, Some(port)) => Box::new(link::BusLink::slcan(port, cli.slcan_baud)?),
        _ => Box::new(link::SimLink::new(cli.node)),
    };
    Ok(client::Client::new(link, cli.node))
}

fn print_rows(rows: &[dictionary::Row], json: bool) -> anyhow::Result<()> {
    if json {
        println!("{}", serde_json::to_string_pretty(rows)?);
    } else {
        print!("{}", dictionary::table_with(rows, dictionary::colour_wanted()));
    }
    Ok(())
}

/// A command's result: its JSON for scripts, else its text (ending in one newline).
fn print_result<T: serde::Serialize + std::fmt::Display>(result: &T, json: bool) -> anyhow::Result<()> {
    if json {
        println!("{}", serde_json::to_string_pretty(result)?);
    } else {
        let text = result.to_string();
        println!("{}", text.trim_end_matches('\n'));
    }
    Ok(())
}

/// `1500ms`, `1.5s` as milliseconds (a CLI value, checked like the dictionary's).
fn duration_ms(flag: &str, text: &str) -> anyhow::Result<u64> {
    let e = myohand_od::by_name("grip.timeout").expect("a time entry");
    let raw = e.sub.parse_value(text, (1, 600_000)).map_err(|err| anyhow::anyhow!("--{flag} {text}: {err}"))?;
    Ok(raw as u64)
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match &cli.command {
        Command::Info { json } => {
            let mut c = connect(&cli)?;
            print_result(&commands::info(&mut c)?, *json)?;
        }
        Command::Params { group, json } => {
            let entries = dictionary::select(group.as_deref())?;
            let mut c = connect(&cli)?;
            print_rows(&commands::rows(&mut c, &entries)?, *json)?;
        }
        Command::Get { name, json } => {
            let e = commands::entry(name)?;
            let mut c = connect(&cli)?;
            let rows = commands::rows(&mut c, &[e])?;
            if *json {
                println!("{}", serde_json::to_string_pretty(&rows[0])?);
            } else {
                print!("{}", dictionary::table(&rows));
            }
        }
        Command::Set { name, value, json } => {
            let mut c = connect(&cli)?;
            let row = commands::set(&mut c, name, value, cli.key_file.as_deref())?;
            print_rows(&[row], *json)?;
        }
        Command::Scan { up_to, json } => {
            let mut c = connect(&cli)?;
            let found = commands::scan(&mut c, *up_to)?;
            if *json {
                println!("{}", serde_json::to_string_pretty(&found)?);
            } else if found.is_empty() {
                println!("no node answered (ids 1..={up_to})");
            } else {
                found.iter().for_each(|row| println!("{row}"));
            }
        }
        Command::RestoreDefaults { yes } => {
            let question = format!("restore the factory defaults of node {} at its next reset?", cli.node);
            commands::confirm(*yes, &question, "nothing was changed")?;
            let key = commands::access_key(cli.key_file.as_deref())?;
            let mut c = connect(&cli)?;
            c.unlock(key)?;
            c.restore_defaults()?;
            println!("the defaults take effect at the next reset of node {} (the access key is kept)", cli.node);
        }
        Command::Monitor { duration, every, csv } => {
            let ms = duration_ms("duration", duration)?;
            let every_ms = duration_ms("every", every)?;
            let mut c = connect(&cli)?;
            let n = bench::monitor(&mut c, ms, every_ms, csv.as_deref())?;
            if let Some(p) = csv {
                eprintln!("recorded {n} samples in {}", p.display());
            }
        }
        Command::Fit {
            calibrate,
            train,
            positions,
            rest,
            contraction,
            target,
            train_for,
            yes,
            profile,
            duration,
            json,
        } => {
            let target = parse_share(target)?;
            let o = fit::Options {
                calibrate: *calibrate,
                train: *train,
                positions: *positions as usize,
                rest_ms: duration_ms("rest", rest)?,
                contract_ms: duration_ms("contraction", contraction)?,
                target,
                train_ms: duration_ms("train-for", train_for)?,
                yes: *yes,
                profile: profile.clone(),
                key_file: cli.key_file.clone(),
                duration_ms: duration_ms("duration", duration)?,
                json: *json,
            };
            let mut c = connect(&cli)?;
            let outcome = fit::run(&mut c, &o)?;
            print_result(&outcome, *json)?;
            if let Some(why) = &outcome.failure {
                anyhow::bail!("the calibration gave no proposal: {why}");
            }
        }
        Command::Test { which } => {
            let mut c = connect(&cli)?;
            match which {
                TestCommand::ClosingTime { json } => {
                    let v = bench::closing_time(&mut c)?;
                    print_result(&v, *json)?;
                }
                TestCommand::GripForce { plot, json } => {
                    let v = bench::grip_force(&mut c, plot.as_deref())?;
                    print_result(&v, *json)?;
                }
            }
        }
        Command::Completions { shell } => {
            use clap::CommandFactory;
            // Into a buffer first: clap_complete panics on a write error (a closed pipe).
            let mut buf = Vec::new();
            clap_complete::generate(*shell, &mut Cli::command(), "myohand", &mut buf);
            use std::io::Write;
            match std::io::stdout().write_all(&buf) {
                Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => return Err(e.into()),
                _ => {}
            }
        }
        Command::Unlock => {
            let key = commands::access_key(cli.key_file.as_deref())?;
            let mut c = connect(&cli)?;
            c.unlock(key)?;
            println!("unlocked");
        }
        Command::Store => {
            let key = commands::access_key(cli.key_file.as_deref())?;
            let mut c = connect(&cli)?;
            c.unlock(key)?;
            if c.store(1, std::time::Duration::from_secs(15))? {
                println!("stored");
            } else {
                println!("stored; the hand commits it to memory when the motor is idle (storage.pending)");
            }
        }
        Command::Grip { action, value, speed, duration, json } => {
            let code = commands::grip_code(action)?;
            let speed_e = myohand_od::by_name("command.speed").expect("entry");
            let speed = speed_e.parse_value(speed).map_err(|e| anyhow::anyhow!("--speed {speed}: {e}"))? as u16;
            let (mut ap, mut force) = (0u16, 0u16);
            let need = |what: &str| anyhow::anyhow!("`grip {action}` needs a value, e.g. `grip {action} {what}`");
            match code {
                myohand_od::table::command::APERTURE => {
                    let v = value.as_deref().ok_or_else(|| need("50mm"))?;
                    ap = myohand_od::by_name("command.aperture")
                        .expect("entry")
                        .parse_value(v)
                        .map_err(|e| anyhow::anyhow!("{v}: {e}"))? as u16;
                }
                myohand_od::table::command::FORCE => {
                    let v = value.as_deref().ok_or_else(|| need("30N"))?;
                    force = myohand_od::by_name("command.force")
                        .expect("entry")
                        .parse_value(v)
                        .map_err(|e| anyhow::anyhow!("{v}: {e}"))? as u16;
                }
                _ if value.is_some() => anyhow::bail!("`grip {action}` takes no value"),
                _ => {}
            }
            let ms = duration_ms("duration", duration)?;
            let mut c = connect(&cli)?;
            commands::grip(&mut c, code, speed, ap, force, ms)?;
            print_result(&commands::status(&mut c)?, *json)?;
        }
        Command::Demo { out } => demo::run(cli.node, out)?,
        Command::Log { action } => match action {
            LogCommand::Record { file, duration, start } => {
                let ms = duration_ms("duration", duration)?;
                let c = connect(&cli)?;
                let mut rec = log::Recorder::new(c.into_link()?);
                if *start {
                    link::Link::send(
                        &mut rec,
                        myohand_wire::nmt::NmtFrame::new(myohand_wire::nmt::NmtCommand::StartRemoteNode, cli.node)
                            .to_frame(),
                    );
                }
                link::Link::wait(&mut rec, ms);
                let n = rec.save(file)?;
                println!("recorded {n} frames in {}", file.display());
            }
            LogCommand::Replay { file, speed } => {
                if !(*speed > 0.0 && speed.is_finite()) {
                    anyhow::bail!("--speed must be a positive number, not {speed}");
                }
                let entries = log::load(file)?;
                let mut c = connect(&cli)?;
                let n = log::replay(c.link()?, &entries, *speed);
                println!("replayed {n} frames from {}", file.display());
            }
            LogCommand::Check { file, json } => {
                let entries = log::load(file)?;
                let s = log::summary(&entries);
                if *json {
                    println!("{}", serde_json::to_string_pretty(&s)?);
                } else {
                    println!(
                        "{}: {} frames over {:.3} s",
                        file.display(),
                        s["frames"],
                        s["duration_s"].as_f64().unwrap_or(0.0)
                    );
                    for (id, n) in s["by_id"].as_object().into_iter().flatten() {
                        println!("  {id}  {n}");
                    }
                }
            }
        },
        Command::Profile { action } => match action {
            ProfileCommand::Export { file, comment } => {
                let mut c = connect(&cli)?;
                let n = profile::export(&mut c, file, comment, cli.node)?;
                println!("exported {n} settings to {}", file.display());
            }
            ProfileCommand::Diff { file } => {
                let p = profile::load(file)?;
                let mut c = connect(&cli)?;
                let changes = profile::plan(&mut c, &p)?;
                if changes.is_empty() {
                    println!("the hand already has every setting of {}", file.display());
                } else {
                    print!("{}", profile::describe(&changes));
                }
            }
            ProfileCommand::Import { file, yes } => {
                let p = profile::load(file)?;
                let mut c = connect(&cli)?;
                let changes = profile::plan(&mut c, &p)?;
                if changes.is_empty() {
                    println!("nothing to change: the hand already has every setting of {}", file.display());
                    return Ok(());
                }
                print!("{}", profile::describe(&changes));
                let question = format!("write these {} settings to the hand?", changes.len());
                commands::confirm(*yes, &question, "nothing was written")?;
                let key = commands::access_key(cli.key_file.as_deref())?;
                profile::apply(&mut c, &changes, key)?;
                println!("imported {} settings, stored and verified", changes.len());
            }
        },
        Command::Dictionary { group, json } => {
            let rows: Vec<_> = dictionary::select(group.as_deref())?
                .iter()
                .map(|e| dictionary::row(e, dictionary::default_raw(e, cli.node), cli.node))
                .collect();
            print_rows(&rows, *json)?;
        }
        Command::Eds { output } => write_out(output.clone(), &myohand_od::eds::generate())?,
        Command::Objects { output } => write_out(output.clone(), &myohand_od::docs::generate())?,
        Command::Kinematics { which, plots, json } => kinematics::command(
            which.as_ref().map(|w| match w {
                KinematicsCommand::Tridigital => kinematics::Which::Tridigital,
                KinematicsCommand::Cable { grip } => kinematics::Which::Cable(grip.clone()),
                KinematicsCommand::Optimize => kinematics::Which::Optimize,
            }),
            plots.as_deref(),
            *json,
        )?,
    }
    Ok(())
}

#[allow(unsafe_code)] // the one signal disposition, set before any thread starts
fn main() -> std::process::ExitCode {
    // Output piped into `head` or `grep -q` that stops reading ends the tool quietly, as
    // for any Unix filter, instead of a panic on the broken pipe.
    // SAFETY: restoring the default disposition of one signal, before any thread starts.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    match run(Cli::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("myohand: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
