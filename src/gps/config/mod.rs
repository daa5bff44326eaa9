//! Everything a GPS run needs, as one TOML file (see `experiments/*.toml`). Unknown keys
//! are errors that name the key; every value is checked before any work starts.
//!
//! This module is the schema and its defaults; `load.rs` reads a file (with its
//! `base = "other.toml"` merged) and compares configs, `validate.rs` checks every value.

use std::path::PathBuf;

use anyhow::{Result, ensure};
use serde::{Deserialize, Serialize};

use super::optimizer::OptimizerConfig;
use crate::backend::Backend;
use crate::ddp::biped::DdpSettings;
use crate::policy::PolicyConfig;
use crate::task::RewardConfig;

/// Which terrains to train on: the first `n` fixed training terrains, or a list of
/// names or files.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum TerrainChoice {
    Count(usize),
    Names(Vec<String>),
}

impl TerrainChoice {
    pub fn names(&self) -> Result<Vec<String>> {
        Ok(match self {
            TerrainChoice::Count(n) => {
                ensure!(
                    (1..=10).contains(n),
                    "train_terrains must be between 1 and 10 (the fixed training terrains), got {n}"
                );
                (0..*n).map(|i| format!("train-{i:02}")).collect()
            }
            TerrainChoice::Names(v) => {
                ensure!(!v.is_empty(), "train_terrains is an empty list");
                v.clone()
            }
        })
    }
}

/// The GPS loop's settings (Algorithm 1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GpsSettings {
    /// GPS iterations K.
    pub iterations: usize,
    /// Guiding samples drawn from each terrain's DDP distribution.
    pub guiding_samples: usize,
    /// On-policy samples per terrain per iteration.
    pub on_policy_samples: usize,
    /// Samples per terrain in the working set S_k (0 = all of them).
    pub working_set: usize,
    /// Initial regularizer weight w_r.
    pub wr_initial: f64,
    pub wr_min: f64,
    pub wr_max: f64,
    /// w_r is multiplied by this after an accepted step …
    pub wr_decrease: f64,
    /// … and by this after a rejected one.
    pub wr_increase: f64,
    /// Adaptive guiding samples (GPS 2013): after each iteration's on-policy samples,
    /// DDP runs again on every terrain from its latest distribution with the reward
    /// `r + λ log π_θk`, and the new distribution's samples join the mixture.
    pub adaptive_guiding: bool,
    /// λ, the weight of `log π_θk` in that reward.
    pub adaptive_weight: f64,
    /// DDP iterations per adaptive step.
    pub adaptive_ddp_iterations: usize,
    /// Guiding samples drawn per terrain from each adapted distribution.
    pub adaptive_samples: usize,
    /// Noisy trials scoring the adaptive DDP's line-search candidates (0: the
    /// noise-free return). The 32 of `ddp.robust_trials` accept no step on SIMBICON.
    pub adaptive_robust_trials: usize,
    /// Draw on-policy samples from the supervised initialization before the first
    /// iteration, so θ* is first judged on its own samples as well as DDP's.
    pub sample_initial: bool,
    /// After a rejected iteration, draw on-policy samples from θ* (Algorithm 1's
    /// optional resampling).
    pub resample_best: bool,
    /// The policy's torque noise during GPS, N·m on every joint (absent: the noise the
    /// supervised fit learned). On-policy samples are drawn with it and Φ holds it
    /// fixed; the fitted noise is the imitation's residual, tens of N·m, and samples
    /// that noisy say little about the policy's mean, which is what is evaluated.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub policy_std: Option<f64>,
    /// Fit the supervised initialization to the guiding samples that walked only (a
    /// fallen body's torques teach nothing); all of them when none walked.
    pub init_successful_only: bool,
    /// Incremental training over the terrains ([`crate::gps::curriculum`]); off by
    /// default.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub curriculum: Option<super::curriculum::Curriculum>,
    /// How θ_k is judged against θ* ([`Acceptance`]); the paper's estimate by default.
    #[serde(skip_serializing_if = "Acceptance::is_estimate")]
    pub acceptance: Acceptance,
    /// The policy search that improves θ⁰ ([`Algorithm`]); the paper's by default.
    #[serde(skip_serializing_if = "Algorithm::is_importance")]
    pub algorithm: Algorithm,
}

/// The policy search after the supervised initialization θ⁰ (`gps.algorithm`); both
/// start from the same θ⁰, so a pair of runs that differ only here compares the two.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Algorithm {
    /// The paper's importance-sampled GPS (Algorithm 1, [`crate::gps::train()`]).
    #[default]
    Importance,
    /// Mirror-descent GPS (Montgomery and Levine 2016, [`crate::mdgps`]), as `[mdgps]`
    /// sets it; `gps.iterations` counts its iterations, and the keys of Φ, w_r and
    /// the importance-sampled acceptance are not read.
    Mdgps,
}

impl Algorithm {
    fn is_importance(&self) -> bool {
        *self == Algorithm::Importance
    }

    pub fn name(self) -> &'static str {
        match self {
            Algorithm::Importance => "importance",
            Algorithm::Mdgps => "mdgps",
        }
    }
}

/// What mirror-descent GPS's S-step regresses the network onto at a sample's state `x`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SStepTarget {
    /// The C-step controller's mean `K x + k` (Berkeley GPS): at ε → 0 this is π̄'s
    /// mean, the network's linear fit, not the network.
    Controller,
    /// The network's own mean plus the C-step's change of π̄ there,
    /// `μ_θ(x) + (K x + k) − (K̄ x + k̄)`: at ε → 0 the network itself.
    Change,
}

/// Mirror-descent GPS (`[mdgps]`, read with `gps.algorithm = "mdgps"`). The defaults are
/// the variant that did best on the validation terrains in `bench mdgps-iterations`
/// (`experiments/results/mdgps/README.md`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MdgpsSettings {
    /// On-policy samples per terrain per iteration.
    pub samples: usize,
    /// The prior strength of the fitted dynamics and of π̄, in samples.
    pub strength: f64,
    /// The C-step's bound on the mean KL per step to π̄, nats.
    pub epsilon: f64,
    /// The on-policy samples' action noise, N·m on every joint.
    pub policy_std: f64,
    pub target: SStepTarget,
    /// The torque weight of the C-step's cost, in place of the return's (the paper's
    /// 10⁻⁴): the torque term is 99% of walking's cost there, and at that weight the
    /// C-step's quadratic model, which cannot see falls, trades walking for torque.
    pub cost_torque_weight: f64,
    /// Undo a step whose policy's own samples walk less than the last accepted
    /// policy's, by more than two standard errors of the difference, and halve ε.
    pub guard: bool,
    /// Adapt each terrain's bound by the step rule: its multiplier of ε (in [0.5, 3])
    /// follows the last step's predicted gain against the gain its samples' mean return
    /// showed (Berkeley MDGPS's rule, with Monte Carlo returns for the actual gain).
    pub step_rule: bool,
    /// Take a step only where the simulator shows it, as DDP's KL mode does: the
    /// S-step's policy, drawn on the noise of the iteration's samples on every training
    /// terrain, must walk as often and raise their return (the C-step's) by more than one
    /// standard error of the paired difference; else θ stays, and ε halves where it
    /// walked less or gained nothing. Off by default, so that the MDGPS grid's cells stay
    /// what they ran; on, it did better than the defaults on validation over 16 pairs
    /// (`experiments/results/mdgps/README.md#screening`).
    pub verify: bool,
    /// A recurrent network's memory in the C-step's planned state, beside the biped's
    /// (the paper's suggestion): the dynamics, π̄ and the controller see it, where
    /// otherwise its variation is noise in π̄. Only for a recurrent network.
    pub memory_in_state: bool,
    /// The S-step's optimizer, warm-started from θ each iteration.
    pub s_step: OptimizerConfig,
}

impl Default for MdgpsSettings {
    fn default() -> Self {
        Self {
            samples: 20,
            strength: 1.0,
            epsilon: 0.01,
            policy_std: 10.0,
            target: SStepTarget::Change,
            cost_torque_weight: 1e-5,
            guard: true,
            step_rule: false,
            verify: false,
            memory_in_state: false,
            s_step: OptimizerConfig::default(),
        }
    }
}

impl MdgpsSettings {
    fn is_default(&self) -> bool {
        *self == Self::default()
    }
}

/// The rule that accepts θ_k as θ* (Algorithm 1, step 4's comparison).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Acceptance {
    /// The paper's: θ_k's estimated return (Φ without the regularizer, importance-sampled
    /// over every sample) beats θ*'s.
    #[default]
    Estimate,
    /// That, and θ_k's own new samples succeed (walk, by the evaluation's criterion) at
    /// least as often as θ*'s own samples on the same terrains. After θ⁰ the estimate
    /// is nearly the mean return of each policy's own samples (they carry 98–100% of
    /// its weight), and that return can rise while the walking falls (issue 28's
    /// remedy).
    OwnSuccess,
}

impl Acceptance {
    fn is_estimate(&self) -> bool {
        *self == Acceptance::Estimate
    }
}

impl Default for GpsSettings {
    fn default() -> Self {
        Self {
            iterations: 10,
            guiding_samples: 80,
            on_policy_samples: 10,
            working_set: 0,
            wr_initial: 1e-2,
            wr_min: 1e-6,
            wr_max: 1e2,
            wr_decrease: 0.1,
            wr_increase: 10.0,
            adaptive_guiding: false,
            adaptive_weight: 1.0,
            adaptive_ddp_iterations: 3,
            adaptive_samples: 10,
            adaptive_robust_trials: 0,
            sample_initial: true,
            resample_best: true,
            init_successful_only: true,
            policy_std: None,
            curriculum: None,
            acceptance: Acceptance::Estimate,
            algorithm: Algorithm::Importance,
        }
    }
}

/// How the initialization θ⁰ is made: every reported result names it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Recipe {
    /// The paper's: maximum likelihood of the guiding samples' actions.
    Paper,
    /// That fit, then DAgger rounds with SIMBICON labelling the network's own states:
    /// an interactive expert, beyond the paper.
    Dagger,
}

impl Recipe {
    pub fn name(self) -> &'static str {
        match self {
            Recipe::Paper => "paper",
            Recipe::Dagger => "dagger",
        }
    }
}

/// A whole run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// The run's name: its logs go to `runs/<name>/`, its checkpoints to `models/<name>/`.
    pub name: String,
    pub policy: PolicyConfig,
    /// Training terrains: a count of the fixed ones (`train-00` …) or a list.
    pub train_terrains: TerrainChoice,
    /// Validation terrains, evaluated after every iteration: where settings are chosen
    /// by looking at results.
    #[serde(default = "default_val_terrains")]
    pub val_terrains: Vec<String>,
    /// Held-out test terrains, evaluated after every iteration and only reported.
    #[serde(default = "default_test_terrains")]
    pub test_terrains: Vec<String>,
    #[serde(default)]
    pub gps: GpsSettings,
    /// Mirror-descent GPS, with `gps.algorithm = "mdgps"` (left out of a config that
    /// keeps the defaults, so that older runs resume unchanged).
    #[serde(default, skip_serializing_if = "MdgpsSettings::is_default")]
    pub mdgps: MdgpsSettings,
    /// The optimizer of Φ in each GPS iteration.
    pub optimizer: OptimizerConfig,
    /// The optimizer of the supervised initialization.
    pub init_optimizer: OptimizerConfig,
    /// How the initialization θ⁰ is made (absent: `dagger` when `[dagger]` has rounds,
    /// else `paper`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub initialization: Option<Recipe>,
    /// DAgger rounds after the supervised fit (none by default).
    #[serde(default)]
    pub dagger: super::dagger::DaggerSettings,
    /// Control steps per trial (the paper's 700).
    #[serde(default = "default_steps")]
    pub steps: usize,
    /// Motor noise standard deviation, N·m per joint per step.
    #[serde(default = "default_motor_noise")]
    pub motor_noise: f64,
    #[serde(default)]
    pub ddp: DdpSettings,
    /// The return every consumer optimizes and reports: Φ and its estimates, the
    /// acceptance test, DDP's cost and noisy scoring, the logged returns (absent: the
    /// paper's).
    #[serde(default, skip_serializing_if = "RewardConfig::is_paper")]
    pub reward: RewardConfig,
    /// Policy inputs the network never sees, as indices of `task::FEATURE_NAMES`
    /// (e.g. `[29]`, the lowest sole's height above the ground: terrain information
    /// beyond the paper's list); their standardized inputs are held at 0.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub ignored_features: Vec<usize>,
    /// Noisy evaluation trials per terrain (the paper's 5).
    #[serde(default = "default_trials")]
    pub eval_trials: usize,
    #[serde(default = "default_backend")]
    pub device: Backend,
    #[serde(default)]
    pub seed: u64,
    /// Flush denormal floats to zero in the training threads.
    #[serde(default = "default_true")]
    pub flush_denormals: bool,
    #[serde(default = "default_runs_dir")]
    pub runs_dir: PathBuf,
    #[serde(default = "default_models_dir")]
    pub models_dir: PathBuf,
}

fn default_val_terrains() -> Vec<String> {
    crate::terrain::set_names(crate::terrain::TerrainSet::Val)
}
fn default_test_terrains() -> Vec<String> {
    crate::terrain::set_names(crate::terrain::TerrainSet::Test)
}
fn default_steps() -> usize {
    700
}
fn default_motor_noise() -> f64 {
    crate::simulator::SimConfig::default().motor_noise
}
fn default_trials() -> usize {
    5
}
fn default_backend() -> Backend {
    Backend::DEFAULT
}
fn default_true() -> bool {
    true
}
fn default_runs_dir() -> PathBuf {
    PathBuf::from("runs")
}
fn default_models_dir() -> PathBuf {
    PathBuf::from("models")
}

mod load;
mod validate;

impl TrainConfig {
    /// The initialization's recipe, said or inferred from `[dagger]`.
    pub fn recipe(&self) -> Recipe {
        self.initialization.unwrap_or(if self.dagger.rounds > 0 {
            Recipe::Dagger
        } else {
            Recipe::Paper
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("gps-config-{name}-{}", std::process::id()));
        std::fs::remove_dir_all(&d).ok();
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn a_config_on_a_base_is_the_base_with_its_keys_merged_over_it() {
        let d = dir("base");
        let smoke = crate::data::dir().unwrap().join("smoke.toml");
        std::fs::copy(&smoke, d.join("smoke.toml")).unwrap();
        std::fs::write(
            d.join("child.toml"),
            "base = \"smoke.toml\"\nname = \"child\"\n[gps]\niterations = 7\n",
        )
        .unwrap();
        std::fs::write(
            d.join("grandchild.toml"),
            "base = \"child.toml\"\nseed = 5\n",
        )
        .unwrap();
        let (base, _) = TrainConfig::load(smoke.to_str().unwrap()).unwrap();
        let (child, _) = TrainConfig::load(d.join("grandchild.toml").to_str().unwrap()).unwrap();
        // Exactly the three keys differ; the rest of [gps] is the base's.
        assert_eq!(
            base.differing_keys(&child).unwrap(),
            vec!["gps.iterations", "name", "seed"]
        );
        assert_eq!((child.gps.iterations, child.seed), (7, 5));
        std::fs::write(d.join("loop.toml"), "base = \"loop.toml\"\n").unwrap();
        let e = TrainConfig::load(d.join("loop.toml").to_str().unwrap()).unwrap_err();
        assert!(format!("{e:#}").contains("cycle"), "{e:#}");
    }

    #[test]
    fn the_recipe_is_said_or_inferred_and_must_agree_with_dagger() {
        let (mut c, _) = TrainConfig::load("smoke").unwrap();
        assert_eq!(c.recipe(), Recipe::Paper);
        c.dagger.rounds = 2;
        assert_eq!(c.recipe(), Recipe::Dagger);
        c.initialization = Some(Recipe::Paper);
        assert!(format!("{:#}", c.validate().unwrap_err()).contains("rounds = 2"));
        c.dagger.rounds = 0;
        c.initialization = Some(Recipe::Dagger);
        assert!(c.validate().is_err());
        c.initialization = Some(Recipe::Paper);
        c.validate().unwrap();
    }

    #[test]
    fn the_return_parses_stays_out_of_default_configs_and_is_checked() {
        let (mut c, _) = TrainConfig::load("smoke").unwrap();
        assert!(c.reward.is_paper());
        // A config that does not set it serializes as before (caches and resumes hold).
        assert!(!toml::to_string(&c).unwrap().contains("reward"));
        let parsed: crate::task::RewardConfig =
            toml::from_str("failure_aware = true\ntorque = \"clamped\"").unwrap();
        assert!(parsed.failure_aware);
        assert_eq!(parsed.torque, crate::task::TorqueTerm::Clamped);
        assert_eq!(parsed.failure_cost, crate::task::LIMP_FALL_COST);
        assert_eq!(parsed.name(), "failure-aware(20.8)+clamped-torque");
        assert!(toml::from_str::<crate::task::RewardConfig>("torque = \"applied\"").is_err());
        assert!(toml::from_str::<crate::task::RewardConfig>("failure = true").is_err());
        c.reward = parsed;
        c.validate().unwrap();
        let written = toml::to_string(&c).unwrap();
        assert!(written.contains("failure_aware = true"), "{written}");
        c.reward.failure_cost = f64::NAN;
        let e = format!("{:#}", c.validate().unwrap_err());
        assert!(e.contains("reward.failure_cost"), "{e}");
        c.reward.failure_cost = -1.0;
        assert!(c.validate().is_err());
    }

    #[test]
    fn mdgps_is_named_by_the_algorithm_stays_out_of_default_configs_and_is_checked() {
        let (mut c, _) = TrainConfig::load("smoke").unwrap();
        assert_eq!(c.gps.algorithm, Algorithm::Importance);
        let text = toml::to_string(&c).unwrap();
        assert!(
            !text.contains("algorithm") && !text.contains("mdgps"),
            "{text}"
        );
        // [mdgps] without the algorithm that reads it is a mistake, named.
        c.mdgps.epsilon = 0.1;
        let e = format!("{:#}", c.validate().unwrap_err());
        assert!(e.contains("gps.algorithm = \"mdgps\""), "{e}");
        c.gps.algorithm = Algorithm::Mdgps;
        c.validate().unwrap();
        let written = toml::to_string(&c).unwrap();
        assert!(written.contains("algorithm = \"mdgps\""), "{written}");
        let parsed: TrainConfig = toml::from_str(&written).unwrap();
        assert_eq!(parsed, c);
        for (edit, key) in [
            (
                (|c: &mut TrainConfig| c.mdgps.samples = 1) as fn(&mut TrainConfig),
                "mdgps.samples",
            ),
            (|c| c.mdgps.epsilon = 0.0, "mdgps.epsilon"),
            (|c| c.mdgps.strength = f64::NAN, "mdgps.strength"),
            (|c| c.mdgps.policy_std = -1.0, "mdgps.policy_std"),
            (
                |c| c.mdgps.cost_torque_weight = f64::INFINITY,
                "mdgps.cost_torque_weight",
            ),
            (|c| c.gps.adaptive_guiding = true, "gps.adaptive_guiding"),
            // The smoke network is feed-forward: it has no memory to plan.
            (|c| c.mdgps.memory_in_state = true, "mdgps.memory_in_state"),
            (
                |c| c.gps.acceptance = Acceptance::OwnSuccess,
                "gps.acceptance",
            ),
        ] {
            let mut bad = c.clone();
            edit(&mut bad);
            let e = format!("{:#}", bad.validate().unwrap_err());
            assert!(e.contains(key), "{key}: {e}");
        }
        assert!(toml::from_str::<GpsSettings>("algorithm = \"mirror\"").is_err());
        assert!(toml::from_str::<MdgpsSettings>("target = \"network\"").is_err());
        assert!(toml::from_str::<MdgpsSettings>("epsilonn = 1.0").is_err());
    }

    #[test]
    fn the_acceptance_rule_parses_stays_out_of_default_configs_and_needs_theta0s_samples() {
        let (mut c, _) = TrainConfig::load("smoke").unwrap();
        assert_eq!(c.gps.acceptance, Acceptance::Estimate);
        // A config that does not set it serializes as before (runs resume unchanged).
        assert!(!toml::to_string(&c).unwrap().contains("acceptance"));
        let parsed: GpsSettings = toml::from_str("acceptance = \"own-success\"").unwrap();
        assert_eq!(parsed.acceptance, Acceptance::OwnSuccess);
        assert!(toml::from_str::<GpsSettings>("acceptance = \"own\"").is_err());
        c.gps.acceptance = Acceptance::OwnSuccess;
        c.validate().unwrap();
        c.gps.sample_initial = false;
        let e = format!("{:#}", c.validate().unwrap_err());
        assert!(e.contains("gps.sample_initial"), "{e}");
    }
}
