//! SIMBICON (Yin, Loken and van de Panne 2007), the demonstrator: a four-state machine
//! per stride, PD control toward per-state targets, balance feedback on the swing hip,
//! and the torso held upright in the world frame through the stance hip.
//!
//! The gait parameters live in `experiments/simbicon.toml`; see
//! `../shared/reference/simbicon.md` for the published gait this one was tuned from.
//!
//! One addition for rough terrain: the demonstrator sees the ground (the learned
//! policies do not). The ground's slope angle a little ahead of the hip shifts the
//! torso, swing-hip, swing-knee and stance-ankle targets by per-gait gains
//! ([`SlopeGains`]), so the walker leans into climbs and lifts its feet over them.
//! And one for the paper's speed target: the torso leans back when the walker is too
//! fast and forward when too slow ([`SpeedGains`]).

use std::path::Path;

use anyhow::{Context, Result, ensure};
use serde::{Deserialize, Serialize};

use crate::biped::{self, ACTION_DIM, Action, Joint, Leg, NQ, Skeleton};
use std::sync::Arc;

use crate::rollout::{Controller, Observation};
use crate::terrain::Terrain;

/// Proportional and derivative gains of one PD servo.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pd {
    pub kp: f64,
    pub kd: f64,
}

impl Pd {
    fn torque(self, target: f64, angle: f64, rate: f64) -> f64 {
        self.kp * (target - angle) - self.kd * rate
    }
}

/// Gains of every servo.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Gains {
    /// The torso's world angle, servoed through the stance hip.
    pub torso: Pd,
    /// The swing thigh's world angle.
    pub swing_hip: Pd,
    pub knee: Pd,
    pub stance_ankle: Pd,
    pub swing_ankle: Pd,
}

/// Targets of one state of the machine (states 2 and 3 mirror 0 and 1).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StateTargets {
    /// How long the state lasts, s; absent: until the swing foot touches down.
    #[serde(default)]
    pub duration: Option<f64>,
    /// Balance feedback gain on the hip's horizontal distance from the stance ankle.
    pub cd: f64,
    /// Balance feedback gain on the hip's horizontal velocity.
    pub cv: f64,
    /// Torso angle in the world frame (negative leans forward), rad.
    pub torso: f64,
    /// Swing thigh angle in the world frame before feedback, rad.
    pub swing_hip: f64,
    pub swing_knee: f64,
    pub swing_ankle: f64,
    pub stance_knee: f64,
    pub stance_ankle: f64,
}

/// How much the ground's slope angle α (rad, positive uphill) shifts the targets:
/// each target moves by `gain · α`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SlopeGains {
    /// How far ahead of the hip the slope is measured, m (averaged from the hip there).
    pub look_ahead: f64,
    pub torso: f64,
    pub swing_hip: f64,
    pub swing_knee: f64,
    pub stance_ankle: f64,
}

/// Speed regulation through the torso: its target leans back by `torso` rad per m/s
/// of forward speed above `target` (and forward below it).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpeedGains {
    /// The speed to hold, m/s.
    pub target: f64,
    pub torso: f64,
}

/// A SIMBICON gait: what `experiments/simbicon.toml` holds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Gait {
    pub gains: Gains,
    #[serde(default)]
    pub slope: SlopeGains,
    #[serde(default)]
    pub speed: SpeedGains,
    /// States 0 (after the stance foot lands) and 1 (until the swing foot lands).
    pub states: [StateTargets; 2],
    /// Shortest time in state 1 before a touchdown may end it, s.
    pub min_swing_time: f64,
}

impl Gait {
    /// Reads a gait file, rejecting unknown keys and bad values with the file's name.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read gait file {}", path.display()))?;
        let gait: Gait = toml::from_str(&text)
            .with_context(|| format!("gait file {} is invalid", path.display()))?;
        gait.validate()
            .with_context(|| format!("gait file {} is invalid", path.display()))?;
        Ok(gait)
    }

    /// The committed gait, `experiments/simbicon.toml`.
    pub fn default_path() -> std::path::PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("experiments")
            .join("simbicon.toml")
    }

    pub fn validate(&self) -> Result<()> {
        let g = &self.gains;
        for (name, pd) in [
            ("torso", g.torso),
            ("swing_hip", g.swing_hip),
            ("knee", g.knee),
            ("stance_ankle", g.stance_ankle),
            ("swing_ankle", g.swing_ankle),
        ] {
            ensure!(
                pd.kp.is_finite() && pd.kd.is_finite() && pd.kp >= 0.0 && pd.kd >= 0.0,
                "gains.{name} must have finite, non-negative kp and kd"
            );
        }
        let first = self.states[0].duration;
        ensure!(
            first.is_some_and(|d| d > 0.0 && d.is_finite()),
            "states[0].duration must be a positive number of seconds"
        );
        ensure!(
            self.states[1].duration.is_none(),
            "states[1] ends at the swing foot's touchdown: it takes no duration"
        );
        ensure!(self.min_swing_time >= 0.0, "min_swing_time must be ≥ 0");
        let sl = &self.slope;
        ensure!(
            [
                sl.look_ahead,
                sl.torso,
                sl.swing_hip,
                sl.swing_knee,
                sl.stance_ankle
            ]
            .iter()
            .all(|g| g.is_finite())
                && sl.look_ahead >= 0.0,
            "slope gains must be finite and look_ahead ≥ 0"
        );
        ensure!(
            self.speed.target.is_finite() && self.speed.torso.is_finite(),
            "speed gains must be finite"
        );
        Ok(())
    }
}

/// The SIMBICON controller: a [`Gait`] on a terrain, plus the machine's current state.
#[derive(Debug, Clone)]
pub struct Simbicon {
    gait: Gait,
    terrain: Arc<Terrain>,
    /// 0..4: 0 and 1 with the left leg in stance, 2 and 3 with the right.
    fsm: usize,
    entered: f64,
}

impl Simbicon {
    pub fn new(gait: Gait, terrain: Arc<Terrain>) -> Self {
        Self {
            gait,
            terrain,
            fsm: 0,
            entered: 0.0,
        }
    }

    pub fn stance(&self) -> Leg {
        if self.fsm < 2 { Leg::Left } else { Leg::Right }
    }

    /// The machine's state, 0..4.
    pub fn fsm_state(&self) -> usize {
        self.fsm
    }

    fn advance(&mut self, obs: &Observation) {
        let elapsed = obs.time - self.entered;
        let swing = self.stance().other() as usize;
        let next = match (self.fsm % 2, self.gait.states[0].duration) {
            (0, Some(d)) => elapsed + 1e-9 >= d,
            _ => elapsed >= self.gait.min_swing_time && obs.foot_contact[swing],
        };
        if next {
            self.fsm = (self.fsm + 1) % 4;
            self.entered = obs.time;
        }
    }
}

impl Controller for Simbicon {
    fn reset(&mut self) {
        self.fsm = 0;
        self.entered = 0.0;
    }

    fn act(&mut self, obs: &Observation) -> Action {
        self.advance(obs);
        let s = obs.state;
        let skeleton = Skeleton::new(&s[..NQ]);
        let mut targets = self.gait.states[self.fsm % 2];
        let slope = &self.gait.slope;
        let x = skeleton.hip[0];
        let alpha = if slope.look_ahead > 0.0 {
            ((self.terrain.height(x + slope.look_ahead) - self.terrain.height(x))
                / slope.look_ahead)
                .atan()
        } else {
            self.terrain.slope(x).atan()
        };
        targets.torso += slope.torso * alpha;
        targets.swing_hip += slope.swing_hip * alpha;
        targets.swing_knee += slope.swing_knee * alpha;
        targets.stance_ankle += slope.stance_ankle * alpha;
        targets.torso += self.gait.speed.torso * (s[NQ + biped::X] - self.gait.speed.target);
        let gains = self.gait.gains;
        let (stance, swing) = (self.stance(), self.stance().other());
        let angle = |leg: Leg, j: Joint| s[3 + leg.joint(j)];
        let rate = |leg: Leg, j: Joint| s[NQ + 3 + leg.joint(j)];
        let mut u = [0.0; ACTION_DIM];

        u[swing.joint(Joint::Knee)] = gains.knee.torque(
            targets.swing_knee,
            angle(swing, Joint::Knee),
            rate(swing, Joint::Knee),
        );
        u[swing.joint(Joint::Ankle)] = gains.swing_ankle.torque(
            targets.swing_ankle,
            angle(swing, Joint::Ankle),
            rate(swing, Joint::Ankle),
        );
        u[stance.joint(Joint::Knee)] = gains.knee.torque(
            targets.stance_knee,
            angle(stance, Joint::Knee),
            rate(stance, Joint::Knee),
        );
        u[stance.joint(Joint::Ankle)] = gains.stance_ankle.torque(
            targets.stance_ankle,
            angle(stance, Joint::Ankle),
            rate(stance, Joint::Ankle),
        );

        // Balance feedback: place the swing foot further ahead when the hip is ahead of
        // the stance ankle or moving fast.
        let d = skeleton.hip[0] - skeleton.ankle[stance as usize][0];
        let v = s[NQ + biped::X];
        let swing_target = targets.swing_hip + targets.cd * d + targets.cv * v;
        let (trunk, trunk_rate) = (s[biped::ANGLE], s[NQ + biped::ANGLE]);
        let swing_world = trunk + angle(swing, Joint::Hip);
        let swing_world_rate = trunk_rate + rate(swing, Joint::Hip);
        let swing_hip = gains
            .swing_hip
            .torque(swing_target, swing_world, swing_world_rate);
        let torso = gains.torso.torque(targets.torso, trunk, trunk_rate);
        u[swing.joint(Joint::Hip)] = swing_hip;
        // The hips' reactions are the only torques on the trunk: the stance hip makes
        // their sum the torso servo's torque.
        u[stance.joint(Joint::Hip)] = -torso - swing_hip;

        for (i, ui) in u.iter_mut().enumerate() {
            let limit = biped::torque_limit(i);
            *ui = ui.clamp(-limit, limit);
        }
        u
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn committed_gait_loads_and_bad_gaits_are_rejected() {
        let gait = Gait::load(&Gait::default_path()).unwrap();
        let text = std::fs::read_to_string(Gait::default_path()).unwrap();
        let bad = text.replacen("min_swing_time", "min_swing_tme", 1);
        let dir = std::env::temp_dir().join(format!("gait-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("bad.toml");
        std::fs::write(&path, bad).unwrap();
        let err = format!("{:#}", Gait::load(&path).unwrap_err());
        assert!(err.contains("min_swing_tme"), "{err}");
        let mut g = gait;
        g.states[0].duration = None;
        assert!(g.validate().is_err());
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn torso_servo_acts_through_the_stance_hip_only() {
        // Upright body at rest, targets chosen so that only the torso term is non-zero
        // at the hips: the two hip torques must sum to minus the torso torque.
        let gait = Gait::load(&Gait::default_path()).unwrap();
        let terrain = Arc::new(Terrain::generate(
            "flat start",
            0,
            crate::terrain::TerrainSpec::default(),
        ));
        let mut c = Simbicon::new(gait, terrain);
        let mut s = [0.0; biped::STATE_DIM];
        s[biped::ANGLE] = 0.1;
        // At the target speed on the flat run-up, no slope or speed feedback acts.
        s[NQ + biped::X] = gait.speed.target;
        let f = [0.0; crate::task::FEATURE_DIM];
        let obs = Observation {
            step: 0,
            time: 0.0,
            state: &s,
            features: &f,
            foot_contact: [true, false],
        };
        let u = c.act(&obs);
        let torso = gait.gains.torso.torque(gait.states[0].torso, 0.1, 0.0);
        let sum = u[Leg::Left.joint(Joint::Hip)] + u[Leg::Right.joint(Joint::Hip)];
        assert!(
            (sum + torso).abs() < 1e-9,
            "hip torques {sum} vs torso {torso}"
        );
    }
}

#[cfg(test)]
mod walking {
    use super::*;
    use crate::rollout::{RolloutConfig, run_trial};
    use crate::simulator::SimConfig;

    #[test]
    fn the_committed_gait_walks_a_training_terrain_at_the_target_speed() {
        let terrain = Arc::new(crate::terrain::resolve("train-00").unwrap());
        let gait = Gait::load(&Gait::default_path()).unwrap();
        let mut c = Simbicon::new(gait, terrain.clone());
        let t = run_trial(
            &terrain,
            &SimConfig::default(),
            &mut c,
            &RolloutConfig::default(),
            0,
        )
        .unwrap();
        assert!(t.outcome.success, "{:?}", t.outcome);
        assert!(
            (1.0..1.4).contains(&t.outcome.mean_speed),
            "{:?}",
            t.outcome
        );
        // The machine alternated legs: both feet carried the walker.
        let steps_on = |leg: usize| t.foot_contacts.iter().filter(|c| c[leg]).count();
        assert!(steps_on(0) > 150 && steps_on(1) > 150);
    }
}
