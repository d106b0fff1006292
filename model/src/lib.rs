//! The model of a mobile manipulator on a skid-steering platform and the cores of its
//! co-simulation: plant, sensor, trajectory and controller, each a pure `step(k, inputs)` with
//! `snapshot()` and `restore()` (the [`core::Core`] trait), and the in-process runner that
//! composes them.
//!
//! The specification is `docs/model.md`; each module cites the section it implements.

pub mod controller;
pub mod core;
pub mod events;
pub mod faults;
pub mod inertia;
pub mod kinematics;
pub mod limits;
pub mod noise;
pub mod params;
pub mod plant;
pub mod reduced;
pub mod robustness;
pub mod runner;
pub mod sample;
pub mod scenario;
pub mod sensor;
pub mod state;
pub mod terrain;
pub mod trajectory;
pub mod trig;

/// Column vectors and square matrices of the two coordinate sets.
pub type Vec5 = nalgebra::Vector5<f64>;
pub type Vec7 = nalgebra::SVector<f64, 7>;
pub type Mat7 = nalgebra::SMatrix<f64, 7, 7>;
