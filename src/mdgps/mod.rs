//! Mirror-descent guided policy search (Montgomery and Levine 2016), the successor the
//! paper proposes, beside the importance-sampled GPS of [`crate::gps`]: it alternates a
//! C-step (each terrain's linear-Gaussian controller improved by LQR on the return's
//! expansion, kept within a KL bound of the policy's linearization) and an S-step (the
//! policy regressed onto those controllers' actions, without importance weights).
//!
//! Built so far, each tested against a closed form or a known system:
//! - [`dynamics`]: time-varying linear-Gaussian dynamics fitted to sampled trajectories
//!   under a prior that pools every time step and sample (normal-inverse-Wishart), so
//!   that a handful of samples per terrain gives a well-posed fit.
//!
//! - [`policy_fit`]: the policy's linearization π̄ by regression of the network's mean
//!   on the samples' states, under the same prior.
//! - [`cost`]: the return's expansion at the samples (before each one's first failure),
//!   negated and averaged per step: the C-step's quadratic cost.
//! - [`lqg`]: linear-Gaussian control on those dynamics: the backward pass on the cost
//!   plus η times the KL to the policy's linearization, the forward marginals, the KL
//!   and the expected cost.
//! - [`c_step`]: the dual search on η that holds the KL at its bound ε, and the step
//!   multiplier's rule.
//! - [`s_step`]: the S-step, the network's mean regressed onto the controllers' means
//!   weighted by their precision (through time for a recurrent network), warm-started.
//! - [`iteration`]: one on-policy iteration joining them per terrain, measured from the
//!   command line by `bench mdgps-iterations` (`experiments/results/mdgps/README.md`).
//! - [`kl_ddp`]: DDP's KL mode, the same C-step applied to SIMBICON's offset law from its
//!   own noisy samples (`ddp --kl-rounds R`).
//! - [`verdict`]: the simulator's verdict on a step, the candidate and the incumbent
//!   drawn on the same noise; the KL mode's rounds and `mdgps.verify`'s check take it.
//! - [`train()`]: the whole run from the same θ⁰ as importance-sampled GPS, with the
//!   success guard and optionally the step rule and the check, resumable at any instant
//!   (`train` with `gps.algorithm = "mdgps"`).
//!
//! A recurrent network's memory enters the C-step as noise in π̄'s covariance, or with
//! `mdgps.memory_in_state` as part of the planned state
//! ([`iteration::planned_states`]).

pub mod c_step;
pub mod cost;
pub mod dynamics;
pub mod iteration;
pub mod kl_ddp;
pub mod lqg;
pub mod policy_fit;
pub mod s_step;
pub mod train;
pub mod verdict;

pub use train::train;
