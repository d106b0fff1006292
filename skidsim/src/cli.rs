//! The command line.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};

#[derive(Parser)]
#[command(name = "skidsim", version, about)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand)]
pub enum Command {
    /// Run a scenario: record samples.csv, plots and summary.json.
    Run(RunArgs),
}

#[derive(Args)]
pub struct RunArgs {
    /// The scenario file (TOML).
    pub scenario: PathBuf,
    /// Compose the cores in this process instead of starting the network of services.
    #[arg(long)]
    pub in_process: bool,
    /// Output directory [default: out/<scenario name>].
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Write every N-th step to samples.csv (the digest and summary still cover every step).
    #[arg(long, value_name = "N", default_value_t = 1,
          value_parser = clap::value_parser!(u64).range(1..))]
    pub every: u64,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// Where the cores of a run execute.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RunMode {
    InProcess,
    Distributed,
}

impl RunArgs {
    pub fn mode(&self) -> RunMode {
        if self.in_process {
            RunMode::InProcess
        } else {
            RunMode::Distributed
        }
    }
}
