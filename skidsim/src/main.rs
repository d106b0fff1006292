//! The skidsim command: run a scenario, record its samples, plot and summarise them.
//!
//! Exit codes: 0 success, 1 the run failed (diverged, or the output could not be written),
//! 2 bad usage or a bad scenario file.

mod cli;
mod csv;
mod plots;
mod record;
mod run;
mod summary;

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let cli = cli::Cli::parse();
    match cli.command {
        cli::Command::Run(args) => run::run(&args),
    }
}
