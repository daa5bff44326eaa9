//! Every value of a config checked before any work starts, each error naming its key.

use anyhow::{Context, Result, bail, ensure};

use super::{Recipe, TrainConfig};
use crate::gps::optimizer::Method;
use crate::policy::Activation;

impl TrainConfig {
    pub fn validate(&self) -> Result<()> {
        self.validate_ignored_features()?;
        self.validate_name()?;
        self.validate_sections()?;
        self.validate_initialization()?;
        self.validate_gps()?;
        self.validate_mdgps()?;
        self.validate_rollouts()?;
        if self.policy.activation == Activation::Relu && self.optimizer.method == Method::Lbfgs {
            eprintln!(
                "note: the paper found LBFGS struggles with ReLU units; it used gradient descent"
            );
        }
        Ok(())
    }

    /// A run name is a directory name, and not the shipped models' one.
    fn validate_name(&self) -> Result<()> {
        ensure!(
            !self.name.is_empty()
                && self
                    .name
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c))
                && !self.name.starts_with('.'),
            "name must be non-empty and use only letters, digits, '-', '_' and '.', got '{}'",
            self.name
        );
        ensure!(
            self.name != "reference",
            "the run name 'reference' is reserved: models/reference/ holds the trained models that ship with the repository"
        );
        Ok(())
    }

    /// Each ignored feature is a feature index, listed once.
    fn validate_ignored_features(&self) -> Result<()> {
        for (i, &k) in self.ignored_features.iter().enumerate() {
            ensure!(
                k < crate::task::FEATURE_DIM,
                "ignored_features: {k} is not a feature index (0 to {})",
                crate::task::FEATURE_DIM - 1
            );
            ensure!(
                !self.ignored_features[..i].contains(&k),
                "ignored_features lists {k} twice"
            );
        }
        Ok(())
    }

    /// The sections that validate themselves, and the terrain sets.
    fn validate_sections(&self) -> Result<()> {
        self.policy.validate().context("in [policy]")?;
        self.reward.validate().context("in [reward]")?;
        self.train_terrains.names()?;
        ensure!(!self.val_terrains.is_empty(), "val_terrains is empty");
        ensure!(!self.test_terrains.is_empty(), "test_terrains is empty");
        self.optimizer.validate().context("in [optimizer]")?;
        self.init_optimizer
            .validate()
            .context("in [init_optimizer]")?;
        self.dagger.validate()?;
        Ok(())
    }

    /// θ⁰'s recipe agrees with its DAgger rounds, and a recurrent net gets whole trajectories.
    fn validate_initialization(&self) -> Result<()> {
        match (self.initialization, self.dagger.rounds) {
            (Some(Recipe::Paper), r) if r > 0 => bail!(
                "initialization = \"paper\" has no DAgger rounds, but [dagger] sets rounds = {r} (use initialization = \"dagger\", or rounds = 0)"
            ),
            (Some(Recipe::Dagger), 0) => {
                bail!("initialization = \"dagger\" needs [dagger] rounds of at least 1")
            }
            _ => {}
        }
        ensure!(
            self.dagger.rounds == 0
                || self.dagger.optimizer.minibatch_steps == 0
                || self.policy.architecture != crate::policy::Architecture::Recurrent,
            "in [dagger.optimizer]: minibatch_steps splits trajectories into independent \
             steps, which a recurrent net cannot use (set minibatch_steps = 0 and minibatch)"
        );
        ensure!(
            self.init_optimizer.minibatch_steps == 0
                || self.policy.architecture != crate::policy::Architecture::Recurrent,
            "in [init_optimizer]: minibatch_steps splits trajectories into independent steps, \
             which a recurrent net cannot use (use minibatch, whole trajectories)"
        );
        Ok(())
    }

    /// `[gps]`: the sample counts, the regularizer's schedule, acceptance and the guiding samples' adaptation.
    fn validate_gps(&self) -> Result<()> {
        let g = &self.gps;
        ensure!(
            g.policy_std.is_none_or(|s| s.is_finite() && s > 0.0),
            "gps.policy_std must be a positive number of N·m"
        );
        if let Some(c) = &g.curriculum {
            let terrains = self.train_terrains.names()?.len();
            c.validate(terrains, g.iterations, g.adaptive_guiding)?;
            ensure!(
                self.dagger.rounds == 0,
                "gps.curriculum starts from the first stage's guiding samples, which DAgger's rounds on every training terrain would undo (use initialization = \"paper\")"
            );
        }
        ensure!(
            g.acceptance == super::Acceptance::Estimate || g.sample_initial,
            "gps.acceptance = \"own-success\" compares θ_k's samples with θ*'s own, so θ⁰ must draw some: it needs gps.sample_initial = true"
        );
        ensure!(
            g.guiding_samples >= 2,
            "gps.guiding_samples must be at least 2"
        );
        ensure!(
            g.on_policy_samples >= 1,
            "gps.on_policy_samples must be at least 1"
        );
        for (key, v) in [
            ("gps.wr_initial", g.wr_initial),
            ("gps.wr_min", g.wr_min),
            ("gps.wr_max", g.wr_max),
        ] {
            ensure!(
                v.is_finite() && v >= 0.0,
                "{key} must be finite and non-negative"
            );
        }
        ensure!(
            g.wr_min <= g.wr_initial && g.wr_initial <= g.wr_max,
            "gps.wr_initial must lie between gps.wr_min and gps.wr_max"
        );
        ensure!(
            g.wr_decrease > 0.0 && g.wr_decrease <= 1.0,
            "gps.wr_decrease must be in (0, 1]"
        );
        ensure!(g.wr_increase >= 1.0, "gps.wr_increase must be at least 1");
        ensure!(
            g.working_set == 0 || g.working_set >= 2,
            "gps.working_set must be 0 (all) or at least 2"
        );
        if g.adaptive_guiding {
            ensure!(
                g.adaptive_weight > 0.0 && g.adaptive_weight.is_finite(),
                "gps.adaptive_weight must be positive"
            );
            ensure!(
                g.adaptive_ddp_iterations >= 1,
                "gps.adaptive_ddp_iterations must be at least 1"
            );
            ensure!(
                g.adaptive_samples >= 1,
                "gps.adaptive_samples must be at least 1"
            );
            ensure!(
                self.ddp.base == crate::ddp::biped::BaseLaw::Demonstrator,
                "gps.adaptive_guiding needs ddp.base = \"demonstrator\" (a linearized base's distribution is stored in torques and cannot be adapted)"
            );
        }
        Ok(())
    }

    /// `[mdgps]`, with `gps.algorithm = "mdgps"`: its counts and bounds, and none of the
    /// importance-sampled loop's extensions, which it does not run.
    fn validate_mdgps(&self) -> Result<()> {
        if self.gps.algorithm != super::Algorithm::Mdgps {
            ensure!(
                self.mdgps == super::MdgpsSettings::default(),
                "[mdgps] is read only with gps.algorithm = \"mdgps\""
            );
            return Ok(());
        }
        let m = &self.mdgps;
        ensure!(
            m.samples >= 2,
            "mdgps.samples must be at least 2 (the local models are fitted to the samples that walk)"
        );
        for (key, v) in [
            ("mdgps.strength", m.strength),
            ("mdgps.epsilon", m.epsilon),
            ("mdgps.policy_std", m.policy_std),
            ("mdgps.cost_torque_weight", m.cost_torque_weight),
        ] {
            ensure!(v.is_finite() && v > 0.0, "{key} must be a positive number");
        }
        m.s_step.validate().context("in [mdgps.s_step]")?;
        ensure!(
            !m.memory_in_state
                || self.policy.architecture == crate::policy::Architecture::Recurrent,
            "mdgps.memory_in_state needs a recurrent network (policy.architecture = \"recurrent\")"
        );
        let g = &self.gps;
        for (on, key) in [
            (g.curriculum.is_some(), "gps.curriculum"),
            (g.adaptive_guiding, "gps.adaptive_guiding"),
            (
                g.acceptance != super::Acceptance::Estimate,
                "gps.acceptance",
            ),
        ] {
            ensure!(
                !on,
                "{key} belongs to importance-sampled GPS; gps.algorithm = \"mdgps\" does not run it"
            );
        }
        Ok(())
    }

    /// The trials: their length, noise, DDP and the evaluation.
    fn validate_rollouts(&self) -> Result<()> {
        crate::rollout::check_steps(self.steps).context("steps")?;
        ensure!(
            self.motor_noise.is_finite() && self.motor_noise >= 0.0,
            "motor_noise must be finite and non-negative"
        );
        self.ddp.validate()?;
        crate::evaluation::check_trials(self.eval_trials).context("eval_trials")?;
        Ok(())
    }
}
