//! The `plant-service` binary: [`plant_service`] behind the lockstep's service command line.

use std::process::ExitCode;

use skidsim_services::service::serve_participant;

fn main() -> ExitCode {
    serve_participant(
        &plant_service::KIND,
        plant_service::subscribe_force,
        plant_service::make,
    )
}
