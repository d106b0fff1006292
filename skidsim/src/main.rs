//! The skidsim command: run a scenario, record its samples, plot and summarise them.
//!
//! Exit codes: 0 success, 1 the run failed (diverged, or the output could not be written),
//! 2 bad usage or a bad scenario file.
//! `skidsim diff`: 0 the runs are identical, 1 they differ, 2 bad input.

mod bench;
mod bench_ab;
mod children;
mod cli;
mod columns;
mod components;
mod continued;
mod credentials;
mod csv;
mod diff;
mod fork;
mod formats;
mod foxglove_view;
mod launch;
mod parquet_samples;
mod placement;
mod plots;
mod process_faults;
mod read_back;
mod record;
mod recorder_state;
mod resume;
mod router;
mod rows;
mod run;
mod run_credentials;
mod run_status;
mod samples;
mod service_binaries;
mod summary;
mod supervisor;

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let cli = cli::Cli::parse();
    match cli.command {
        cli::Command::Run(args) => run::run(&args),
        cli::Command::Record(args) => run::record(&args),
        cli::Command::Resume(args) => resume::resume(&args),
        cli::Command::Diff(args) => diff::diff(&args),
        cli::Command::Bench(args) => match &args.against {
            Some(other) => bench_ab::bench_against(&args, other),
            None => bench::bench(&args),
        },
        cli::Command::Credentials(args) => credentials::credentials(&args),
        cli::Command::Router(args) => router::router(&args),
        cli::Command::Pong(args) => bench::pong(&args),
        cli::Command::Ping(args) => bench::ping_command(&args),
    }
}
