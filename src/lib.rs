//! Guided policy search for deep and recurrent neural network controllers of a planar
//! biped on rough terrain: a reproduction of Levine (2013), "Exploring Deep and
//! Recurrent Architectures for Optimal Control".
//!
//! Data flows one way: [`terrain`] → [`simulator`] (the [`biped`] in rapier2d) →
//! a [`rollout::Controller`] such as [`simbicon`] → a [`rollout::Trajectory`] scored
//! by the [`task`] → [`evaluation`].

pub mod backend;
pub mod biped;
pub mod cli;
pub mod data;
pub mod ddp;
pub mod evaluation;
pub mod fpu;
pub mod gps;
pub mod grid;
pub mod io;
pub mod memory;
pub mod plot;
pub mod policy;
pub mod render;
pub mod rollout;
pub mod seeds;
pub mod simbicon;
pub mod simulator;
pub mod task;
pub mod terrain;
pub mod usage;
