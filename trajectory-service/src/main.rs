//! The `trajectory-service` binary: [`trajectory_service`] behind the lockstep's service command line.

use std::process::ExitCode;

use skidsim_services::service::serve_participant;

fn main() -> ExitCode {
    serve_participant(
        &trajectory_service::KIND,
        |_| Ok(()),
        trajectory_service::make,
    )
}
