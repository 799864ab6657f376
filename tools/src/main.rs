//! `myohand`: the prosthetist's command-line tool. See `myohand --help`.
//!
//! Exit codes: 0 success, 1 error (message on stderr), 2 usage error (clap).

use std::path::PathBuf;

use anyhow::Context;
use clap::{Parser, Subcommand};

mod dictionary;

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
    /// Writes the Markdown reference of the dictionary (stdout by default).
    Objects {
        #[arg(short, long)]
        output: Option<PathBuf>,
    },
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
