//! Guided policy search for deep and recurrent neural network controllers of a planar
//! biped on rough terrain: the reference implementation of Levine (2013), "Exploring
//! Deep and Recurrent Architectures for Optimal Control".
//!
//! This is the manual: each idea of the paper is one module, and its doc comment explains
//! the concept; the README (in the repository) has the results, the commands and a
//! glossary of the terms below.
//!
//! # Data flow
//!
//! Data flows one way, and every controller rolls out through the same code:
//!
//! ```text
//! terrain ──▶ simulator ──▶ controller ──▶ trajectory ──▶ DDP | GPS loss ──▶ policy ──▶ evaluation
//! ```
//!
//! | step | module | what it holds |
//! |---|---|---|
//! | the ground | [`terrain`] | piecewise-linear sloped ground from a seed; the committed train / validation / test terrains |
//! | the body | [`biped`] | SIMBICON's 7-link, 9-degree-of-freedom model: masses, lengths, limits, state layout, kinematics |
//! | the physics | [`simulator`] | the biped as one rapier2d multibody on a terrain: exact state get/set, snapshots, motor noise |
//! | the task | [`task`] | the paper's 30 policy features, its reward, the start state and the success criterion |
//! | the rollout | [`rollout`] | the [`rollout::Controller`] trait, the one function every controller rolls out through, and its step ([`rollout::Episode`]), which the Python environment (`python/`) steps |
//! | the demonstrator | [`simbicon`] | SIMBICON: a state machine of PD targets with balance feedback, adapted to slopes |
//! | trajectory optimization | [`ddp`] | differential dynamic programming (iterative LQG), its linear-Gaussian distribution, and the biped as a DDP problem |
//! | the policies | [`policy`] | shallow, deep and recurrent Burn networks, their fast operations, checkpoints, and the copy rollouts use |
//! | the GPS objective and loop | [`gps`] | Φ as a Burn loss, the optimizers, the sample set, and Algorithm 1 ([`gps::train()`]) in its parts |
//! | the protocol | [`evaluation`] | noisy trials per terrain, success rate, the per-terrain report |
//! | what the return ranks | [`breakdown`] | a controller's return by term and by how its trials ended (walked, fell, stopped), and the break-even fall rates |
//! | many trainings | [`grid`] | grids of configs × terrains × seeds, resumable, and the Figure-2 report |
//! | the paper's future work | [`gps::curriculum`], [`policy::dropout`] | incremental training over terrains, and dropout on the hidden units; [`grid::compare`] pairs them with the paper's grid |
//! | mirror-descent GPS | [`mdgps`] | the paper's proposed successor: dynamics and the policy's linearization fitted to its samples, the KL-bounded C-step, the S-step's regression, and the run ([`mdgps::train()`]) |
//! | which search | [`training`] | the run a config describes, by `gps.algorithm`: importance-sampled GPS or mirror-descent GPS, from the same θ⁰ |
//!
//! Around them: [`seeds`] derives every random stream from (run seed, purpose, index);
//! [`data`] finds the committed data at run time; [`backend`] picks Burn's device;
//! [`render`] and [`plot`] draw rollouts and learning curves, [`tensorboard`] writes
//! TensorBoard's event files; [`bench`](mod@bench) holds the benchmarks `bench` prints (and the
//! reward breakdown); [`io`], [`cli`], [`fpu`],
//! [`memory`] and [`usage`] are the small tools every command shares.
//!
//! # Example
//!
//! The demonstrator walks one second on a generated terrain, through the same rollout
//! every controller uses:
//!
//! ```
//! use std::sync::Arc;
//! use gps_biped::rollout::{RolloutConfig, run_trial};
//! use gps_biped::simbicon::{Gait, Simbicon};
//! use gps_biped::simulator::SimConfig;
//! use gps_biped::terrain::{Terrain, TerrainSpec};
//!
//! let terrain = Arc::new(Terrain::generate("example", 7, TerrainSpec::default()));
//! let mut demonstrator = Simbicon::new(Gait::committed()?, terrain.clone());
//! let config = RolloutConfig { steps: 100, ..RolloutConfig::default() };
//! let noise_seed = 1;
//! let trial = run_trial(&terrain, &SimConfig::default(), &mut demonstrator, &config, noise_seed)?;
//! assert_eq!(trial.len(), 100);
//! assert!(trial.outcome.failure.is_none());
//! assert!(trial.outcome.distance > 0.5, "walked {} m", trial.outcome.distance);
//! # Ok::<(), anyhow::Error>(())
//! ```

pub mod backend;
pub mod bench;
pub mod biped;
pub mod breakdown;
pub mod cli;
pub mod data;
pub mod ddp;
pub mod evaluation;
pub mod fpu;
pub mod gps;
pub mod grid;
pub mod io;
pub mod mdgps;
pub mod memory;
pub mod plot;
pub mod policy;
pub mod render;
pub mod rollout;
pub mod seeds;
pub mod simbicon;
pub mod simulator;
pub mod task;
pub mod tensorboard;
pub mod terrain;
pub mod training;
pub mod usage;
