//! The `controller-service` binary: [`controller_service`] behind the lockstep's service command line.

use std::process::ExitCode;

use skidsim_services::service::serve_participant;

fn main() -> ExitCode {
    serve_participant(
        &controller_service::KIND,
        |_| Ok(()),
        controller_service::make,
    )
}
