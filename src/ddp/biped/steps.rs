//! What a biped rollout keeps beyond its states and actions, and the conversions between
//! DDP's vectors and the simulator's arrays.

use crate::biped::{Action, State};
use crate::ddp::Vector;
use crate::simbicon::Simbicon;
use crate::simulator::Snapshot;
use crate::task::Features;

/// What a biped rollout keeps beyond states and actions: the simulator's snapshot
/// before every step (for finite differences), the torques actually commanded, the
/// feet's contacts and, with the demonstrator as the base, its machine after each
/// step's switch (what its feedback is differentiated with).
#[derive(Clone)]
pub struct Steps {
    pub snapshots: Vec<Snapshot>,
    pub torques: Vec<Vector>,
    pub contacts: Vec<[bool; 2]>,
    /// The observed features, what a policy prior sees.
    pub features: Vec<Features>,
    pub machines: Vec<Simbicon>,
}

pub(super) fn state_of(x: &Vector) -> State {
    std::array::from_fn(|i| x[i])
}

pub(super) fn action_of(u: &Vector) -> Action {
    std::array::from_fn(|i| u[i])
}
