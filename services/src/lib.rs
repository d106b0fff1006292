//! What skidsim's services share over the lockstep runtime (`skidsim-lockstep`, which knows no
//! model): the flags, logging and exit codes of the service binaries and the scenario they read
//! from the time-master ([`service`]), the recorder that rebuilds the run's samples and digest
//! ([`recorder`]), and the events and snapshots of the model's cores ([`cores`]).

pub mod cores;
pub mod recorder;
pub mod service;
