//! The closed loop DDP's offsets act in: SIMBICON itself (the default) or its feedback
//! linearized once along the demonstration, and the controllers that add the offsets.

use crate::biped::{Action, State};
use crate::ddp::{Feedback, Matrix, Vector};
use crate::rollout::{Controller, Observation};
use crate::simbicon::Simbicon;

use super::steps::action_of;

/// What DDP's offsets are added to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BaseLaw {
    /// SIMBICON's feedback linearized once along its demonstration, indexed by time.
    /// Under motor noise a sample's touchdowns drift from the demonstration's, and this
    /// law keeps applying the old stance's feedback: most samples fall on some terrains.
    Linearized,
    /// SIMBICON itself, its state machine running on the trajectory.
    Demonstrator,
}

/// The closed loop DDP's offsets act in, set by
/// [`BipedProblem::demonstration`](super::BipedProblem::demonstration).
#[derive(Debug, Clone)]
pub enum Base {
    /// Offsets are torques.
    None,
    Linearized(BaseFeedback),
    /// A fresh machine, cloned for every rollout.
    Demonstrator(Box<Simbicon>),
}

/// The demonstrator's feedback linearized along its own trajectory:
/// `u ≈ ū_t + K^s_t (x − x̄_t)`.
#[derive(Debug, Clone)]
pub struct BaseFeedback {
    pub states: Vec<Vector>,
    pub gains: Vec<Matrix>,
}

impl BaseFeedback {
    pub(super) fn torque(&self, t: usize, v: &Vector, x: &Vector) -> Vector {
        v + &self.gains[t] * (x - &self.states[t])
    }
}

/// Records the controller's state after every decision's switch, so its feedback can
/// be differentiated afterwards with the state machine frozen.
pub(super) struct Recording {
    pub(super) inner: Simbicon,
    pub(super) after_switch: Vec<Simbicon>,
    pub(super) observations: Vec<(State, [bool; 2], f64)>,
}

impl Controller for Recording {
    fn reset(&mut self) {
        self.inner.reset();
        self.after_switch.clear();
        self.observations.clear();
    }

    fn act(&mut self, obs: &Observation) -> Action {
        let u = self.inner.act(obs);
        self.after_switch.push(self.inner.clone());
        self.observations
            .push((*obs.state, obs.foot_contact, obs.time));
        u
    }
}

/// A DDP feedback law on top of the base driving the biped through the shared rollout
/// path. With the demonstrator as the base and `record`, it keeps the machine after
/// each step's switch and the machine's torques.
pub(super) struct FeedbackController<'a> {
    pub(super) law: &'a Feedback<'a>,
    pub(super) base: &'a Base,
    pub(super) machine: Option<Simbicon>,
    pub(super) record: bool,
    pub(super) recorded: Vec<(Simbicon, Vector)>,
}

impl<'a> FeedbackController<'a> {
    pub(super) fn new(law: &'a Feedback<'a>, base: &'a Base, record: bool) -> Self {
        let machine = match base {
            Base::Demonstrator(m) => Some(m.as_ref().clone()),
            _ => None,
        };
        Self {
            law,
            base,
            machine,
            record,
            recorded: Vec::new(),
        }
    }
}

impl Controller for FeedbackController<'_> {
    fn reset(&mut self) {
        if let Some(m) = &mut self.machine {
            m.reset();
        }
        self.recorded.clear();
    }

    fn act(&mut self, obs: &Observation) -> Action {
        let x = Vector::from_column_slice(obs.state);
        let v = self.law.action(obs.step, &x);
        match (self.base, &mut self.machine) {
            (Base::Linearized(base), _) => action_of(&base.torque(obs.step, &v, &x)),
            (Base::Demonstrator(_), Some(machine)) => {
                let s = Vector::from_column_slice(&machine.act(obs));
                let u = action_of(&(&s + v));
                if self.record {
                    self.recorded.push((machine.clone(), s));
                }
                u
            }
            _ => action_of(&v),
        }
    }
}
