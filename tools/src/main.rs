//! `myohand`: the prosthetist's command-line tool. See `myohand --help`.
//!
//! Exit codes: 0 success, 1 error (message on stderr), 2 usage error (clap).

use std::path::PathBuf;

use anyhow::Context;
use clap::{Parser, Subcommand};

mod dictionary;
mod kinematics;
mod plot;

#[derive(Parser)]
#[command(name = "myohand", version, about = "Tune, test and inspect a myohand prosthetic hand over CANopen")]
struct Cli {
    /// Node id of the hand.
    #[arg(long, global = true, default_value_t = 16, value_parser = clap::value_parser!(u8).range(1..=127))]
    node: u8,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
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

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Dictionary { group, json } => {
            let rows: Vec<_> = dictionary::select(group.as_deref())?
                .iter()
                .map(|e| dictionary::row(e, dictionary::default_raw(e, cli.node), cli.node))
                .collect();
            if json {
                println!("{}", serde_json::to_string_pretty(&rows)?);
            } else {
                print!("{}", dictionary::table(&rows));
            }
            Ok(())
        }
        Command::Eds { output } => write_out(output, &myohand_od::eds::generate()),
        Command::Kinematics { which, plots, json } => {
            if let Some(dir) = plots {
                for f in kinematics::plots(&dir)? {
                    eprintln!("wrote {}", f.display());
                }
                if which.is_none() {
                    return Ok(());
                }
            }
            let values = match which {
                Some(KinematicsCommand::Tridigital) => vec![kinematics::tridigital()],
                Some(KinematicsCommand::Cable { grip }) => vec![kinematics::cable(kinematics::parse_grip(&grip)?)],
                Some(KinematicsCommand::Optimize) => {
                    let v = kinematics::optimize();
                    if json {
                        println!("{}", serde_json::to_string_pretty(&v)?);
                    } else {
                        kinematics::print_optimize(&v);
                    }
                    return Ok(());
                }
                None => vec![
                    kinematics::tridigital(),
                    kinematics::cable(myohand_kinematics::GripMode::Opposed),
                    kinematics::cable(myohand_kinematics::GripMode::Lateral),
                ],
            };
            if json {
                let out = if values.len() == 1 { values[0].clone() } else { serde_json::Value::Array(values) };
                println!("{}", serde_json::to_string_pretty(&out)?);
            } else {
                values.iter().for_each(kinematics::print_summary);
            }
            Ok(())
        }
        Command::Objects { output } => write_out(output, &myohand_od::docs::generate()),
    }
}

fn main() -> std::process::ExitCode {
    match run(Cli::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("myohand: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
