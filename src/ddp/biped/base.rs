//! The closed loop DDP's offsets act in: SIMBICON itself (the default) or its feedback
//! linearized once along the demonstration, and the controllers that add the offsets.

use anyhow::Result;
use rayon::prelude::*;

use crate::biped::{ACTION_DIM, Action, State};
use crate::ddp::{Feedback, Matrix, Rollout, Vector, central_differences};
use crate::rollout::{Controller, Observation};
use crate::simbicon::Simbicon;
use crate::task;

use super::problem::{BipedProblem, Steps, action_of, state_of};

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

/// The closed loop DDP's offsets act in, set by [`BipedProblem::demonstration`].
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

impl BipedProblem {
    /// The torque of offset `v` at state `x` and step `t` of `rollout`: the base's
    /// feedback (SIMBICON's machine as it was at that step) plus `v`.
    pub(super) fn torque(
        &self,
        rollout: &Rollout<Steps>,
        t: usize,
        x: &Vector,
        v: &Vector,
    ) -> Vector {
        match &self.base {
            Base::None => v.clone(),
            Base::Linearized(base) => base.torque(t, v, x),
            Base::Demonstrator(_) => {
                let s = state_of(x);
                let contact = rollout.aux.contacts[t];
                let features = task::features(&s, contact, &self.terrain);
                let obs = Observation {
                    step: t,
                    time: t as f64 * self.sim.control_dt,
                    state: &s,
                    features: &features,
                    foot_contact: contact,
                };
                v + Vector::from_column_slice(&rollout.aux.machines[t].torques(&obs))
            }
        }
    }

    /// `∂u/∂x` of the base at every step of `rollout` (none without a base): SIMBICON's
    /// feedback by central differences with its machine frozen, or the linearization.
    pub(super) fn base_gains(&self, rollout: &Rollout<Steps>) -> Option<Vec<Matrix>> {
        match &self.base {
            Base::None => None,
            Base::Linearized(base) => Some(base.gains.clone()),
            Base::Demonstrator(_) => {
                let zero = Vector::zeros(ACTION_DIM);
                (0..rollout.actions.len())
                    .into_par_iter()
                    .map(|t| {
                        central_differences(
                            |x| Ok(self.torque(rollout, t, x, &zero)),
                            &rollout.states[t],
                            1e-6,
                        )
                    })
                    .collect::<Result<Vec<_>>>()
                    .ok()
            }
        }
    }
}
