//! SIMBICON (Yin, Loken and van de Panne 2007), the demonstrator: a four-state machine
//! per stride, PD control toward per-state targets, balance feedback on the swing hip,
//! and the torso held upright in the world frame through the stance hip.
//!
//! The gait parameters live in `experiments/simbicon.toml`; they were tuned from the
//! walking gait Yin, Loken and van de Panne (2007) published for this 2D model (four
//! states, δt 0.3 s, c_d 0 / 2.2, c_v 0.2 / 0, k_p 300, k_d 30).
//!
//! One addition for rough terrain: the demonstrator sees the ground (the learned
//! policies do not). The ground's slope angle a little ahead of the hip shifts the
//! torso, swing-hip, swing-knee and stance-ankle targets by per-gait gains
//! ([`SlopeGains`]), so the walker leans into climbs and lifts its feet over them.
//! And one for the paper's speed target: the torso leans back when the walker is too
//! fast and forward when too slow ([`SpeedGains`]).
//!
//! # Every switch is a function of the state, and the big one is smooth
//!
//! Published SIMBICON ends state 0 after a fixed time and ignores touchdowns for a minimum
//! swing time. A policy sees no clock, so it cannot tell when those switches come, and they
//! move the swing-hip and knee targets by 0.8 and 1.5 rad (200–375 N·m) at once. This
//! machine ends state 0 when the hip is `hip_ahead` m ahead of the stance ankle, blends
//! state 0's targets into state 1's over the last `blend` m (smoothstep), and lets a
//! touchdown end state 1 once the swing ankle is ahead of the stance ankle. A one-off
//! diagnostic (a deep 50 net fitted to 20 noisy SIMBICON trials on `train-00` by 1500
//! full-batch Adam steps, not kept) measured what each step buys, as the negative
//! log-likelihood per step: 28.8 with the timed machine, 26.9 with the state switch, 25.1
//! adding the touchdown rule, 23.6 adding the blend. The timed gait is kept in
//! `experiments/simbicon-timed.toml` (`demo --gait …`).
//!
//! The swing ankle's gains are low because the control step holds torques for 10 ms and
//! the foot weighs 1 kg: a stiff explicit servo on it would be unstable. The stance ankle's
//! are capped: a stiff one chattered between its torque limits whenever the heel lifted.
//!
//! # How the gait was tuned
//!
//! `experiments/simbicon.toml` started from the published walking gait and was tuned by
//! `tune_simbicon` (a (1+λ) evolution strategy whose score is survival, success, closeness
//! to 1.2 m/s and a little reward) on generated terrains with seeds 5000 and up, never on
//! the fixed terrains, in stages, each starting from the last: 12 terrains × 2 trials
//! without slope feedback; then with slope feedback, 16 × 2 and 24 × 3; then with the
//! ankle gains capped and speed feedback added, the last timed stage:
//!
//! ```sh
//! cargo run --release --bin tune_simbicon -- --gait PREVIOUS.toml --terrains 30 --trials 3 \
//!     --generations 40 --lambda 8 --sigma 0.06 --seed 5 --out runs/gait.toml
//! ```
//!
//! then 13 generations of the same with the state switch (`hip_ahead` starting at the mean
//! of `d` at the timed switch); `blend` and `touchdown_ahead` were then set by hand from a
//! small grid on the training terrains (`demo --set train`), and 10 more generations found
//! nothing better. What it walks is in `experiments/results/README.md`.

use std::path::Path;

use anyhow::{Context, Result, ensure};
use serde::{Deserialize, Serialize};

use crate::biped::{self, ACTION_DIM, Action, Joint, Leg, NQ, Skeleton};
use std::sync::Arc;

use crate::rollout::{Controller, Observation, Trajectory};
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
    /// State 0 only, one of the two: how long it lasts, s (the published machine)…
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub duration: Option<f64>,
    /// …or until the hip is this far ahead of the stance ankle, m: a switch on the
    /// state, which a state-feedback policy can learn to imitate (it sees no clock).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hip_ahead: Option<f64>,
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
    /// A touchdown ends state 1 only once the swing ankle is at least this far ahead of
    /// the stance ankle, m (absent: any touchdown after `min_swing_time` does).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub touchdown_ahead: Option<f64>,
    /// Over the last `blend` metres before `hip_ahead`, state 0's targets and feedback
    /// gains move smoothly to state 1's, so the switch is continuous in the state (no
    /// effect with a timed state 0).
    #[serde(default)]
    pub blend: f64,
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

    /// The committed gait, `simbicon.toml` in the data directory (`experiments/`).
    pub fn default_path() -> Result<std::path::PathBuf> {
        crate::data::path("simbicon.toml")
    }

    /// The committed gait, loaded.
    pub fn committed() -> Result<Self> {
        Self::load(&Self::default_path()?)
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
        for (i, st) in self.states.iter().enumerate() {
            for (name, v) in [
                ("cd", st.cd),
                ("cv", st.cv),
                ("torso", st.torso),
                ("swing_hip", st.swing_hip),
                ("swing_knee", st.swing_knee),
                ("swing_ankle", st.swing_ankle),
                ("stance_knee", st.stance_knee),
                ("stance_ankle", st.stance_ankle),
            ] {
                ensure!(v.is_finite(), "states[{i}].{name} must be finite, got {v}");
            }
        }
        let first = &self.states[0];
        match (first.duration, first.hip_ahead) {
            (Some(d), None) => ensure!(
                d > 0.0 && d.is_finite(),
                "states[0].duration must be a positive number of seconds"
            ),
            (None, Some(d)) => ensure!(d.is_finite(), "states[0].hip_ahead must be finite"),
            _ => anyhow::bail!("states[0] needs exactly one of duration and hip_ahead"),
        }
        ensure!(
            self.states[1].duration.is_none() && self.states[1].hip_ahead.is_none(),
            "states[1] ends at the swing foot's touchdown: it takes no duration or hip_ahead"
        );
        ensure!(self.min_swing_time >= 0.0, "min_swing_time must be ≥ 0");
        ensure!(
            self.touchdown_ahead.is_none_or(f64::is_finite),
            "touchdown_ahead must be finite"
        );
        ensure!(
            self.blend.is_finite() && self.blend >= 0.0,
            "blend must be ≥ 0 (metres)"
        );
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

    pub fn gait(&self) -> Gait {
        self.gait
    }

    /// The torques SIMBICON would have commanded at each of the first `steps` steps of
    /// a recorded trajectory, its machine switching on that trajectory's states.
    pub fn replay(
        gait: Gait,
        terrain: Arc<Terrain>,
        trajectory: &Trajectory,
        steps: usize,
    ) -> Vec<Action> {
        let mut machine = Simbicon::new(gait, terrain);
        (0..steps.min(trajectory.len()))
            .map(|t| machine.act(&trajectory.observation(t)))
            .collect()
    }

    fn advance(&mut self, obs: &Observation) {
        let elapsed = obs.time - self.entered;
        let stance = self.stance();
        let swing = stance.other() as usize;
        let first = &self.gait.states[0];
        let next = if self.fsm.is_multiple_of(2) {
            match (first.duration, first.hip_ahead) {
                (Some(d), _) => elapsed + 1e-9 >= d,
                (None, Some(ahead)) => {
                    let skeleton = Skeleton::new(&obs.state[..NQ]);
                    skeleton.hip[0] - skeleton.ankle[stance as usize][0] >= ahead
                }
                (None, None) => unreachable!("validated: state 0 has a way to end"),
            }
        } else {
            let ahead = self.gait.touchdown_ahead.is_none_or(|ahead| {
                let skeleton = Skeleton::new(&obs.state[..NQ]);
                skeleton.ankle[swing][0] - skeleton.ankle[stance as usize][0] >= ahead
            });
            elapsed >= self.gait.min_swing_time && obs.foot_contact[swing] && ahead
        };
        if next {
            self.fsm = (self.fsm + 1) % 4;
            self.entered = obs.time;
        }
    }
}

impl StateTargets {
    /// `(1 − s)·self + s·other`, field by field.
    fn lerp(&self, other: &StateTargets, s: f64) -> StateTargets {
        let mix = |a: f64, b: f64| a + s * (b - a);
        StateTargets {
            duration: self.duration,
            hip_ahead: self.hip_ahead,
            cd: mix(self.cd, other.cd),
            cv: mix(self.cv, other.cv),
            torso: mix(self.torso, other.torso),
            swing_hip: mix(self.swing_hip, other.swing_hip),
            swing_knee: mix(self.swing_knee, other.swing_knee),
            swing_ankle: mix(self.swing_ankle, other.swing_ankle),
            stance_knee: mix(self.stance_knee, other.stance_knee),
            stance_ankle: mix(self.stance_ankle, other.stance_ankle),
        }
    }
}

impl Simbicon {
    /// The current state's targets before slope and speed feedback; in state 0 with a
    /// `blend`, a smoothstep from state 0's to state 1's as the hip nears `hip_ahead`.
    fn targets(&self, skeleton: &Skeleton) -> StateTargets {
        let [first, second] = &self.gait.states;
        match (self.fsm % 2, first.hip_ahead) {
            (0, Some(ahead)) if self.gait.blend > 0.0 => {
                let d = skeleton.hip[0] - skeleton.ankle[self.stance() as usize][0];
                let s = ((d - (ahead - self.gait.blend)) / self.gait.blend).clamp(0.0, 1.0);
                first.lerp(second, s * s * (3.0 - 2.0 * s))
            }
            (0, _) => *first,
            _ => *second,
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
        self.torques(obs)
    }
}

impl Simbicon {
    /// The torques of the machine's current state for `obs`, without moving the machine
    /// on: what DDP differentiates (a switch is an event of the trajectory, not part of
    /// the feedback law around it).
    pub fn torques(&self, obs: &Observation) -> Action {
        let s = obs.state;
        let skeleton = Skeleton::new(&s[..NQ]);
        let mut targets = self.targets(&skeleton);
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

    /// The observation of `state` at `time`, the left foot on the ground.
    pub(super) fn left_stance<'a>(
        state: &'a biped::State,
        features: &'a crate::task::Features,
        time: f64,
    ) -> Observation<'a> {
        Observation {
            step: 0,
            time,
            state,
            features,
            foot_contact: [true, false],
        }
    }

    #[test]
    fn committed_gait_loads_and_bad_gaits_are_rejected() {
        let gait = Gait::committed().unwrap();
        let text = std::fs::read_to_string(Gait::default_path().unwrap()).unwrap();
        let bad = text.replacen("min_swing_time", "min_swing_tme", 1);
        let dir = std::env::temp_dir().join(format!("gait-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("bad.toml");
        std::fs::write(&path, bad).unwrap();
        let err = format!("{:#}", Gait::load(&path).unwrap_err());
        assert!(err.contains("min_swing_tme"), "{err}");
        let mut g = gait;
        g.states[0].duration = None;
        g.states[0].hip_ahead = None;
        assert!(g.validate().is_err(), "state 0 needs a way to end");
        g.states[0].duration = Some(0.2);
        g.states[0].hip_ahead = Some(0.2);
        assert!(
            g.validate().is_err(),
            "state 0 takes one way to end, not two"
        );
        g.states[0].hip_ahead = None;
        assert!(g.validate().is_ok());
        g.states[1].hip_ahead = Some(0.2);
        assert!(g.validate().is_err(), "state 1 ends at touchdown");
        g.states[1].hip_ahead = None;
        // A state's targets must be finite.
        for bad in [f64::NAN, f64::INFINITY] {
            let mut h = g;
            h.states[1].swing_knee = bad;
            let e = format!("{:#}", h.validate().unwrap_err());
            assert!(e.contains("states[1].swing_knee"), "{e}");
        }
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn torso_servo_acts_through_the_stance_hip_only() {
        // Upright body at rest, targets chosen so that only the torso term is non-zero
        // at the hips: the two hip torques must sum to minus the torso torque.
        let gait = Gait::committed().unwrap();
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
        let u = c.act(&left_stance(&s, &f, 0.0));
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
    use super::tests::left_stance;
    use super::*;
    use crate::rollout::{RolloutConfig, run_trial};
    use crate::simulator::SimConfig;

    #[test]
    fn the_committed_gait_walks_a_training_terrain_at_the_target_speed() {
        let terrain = Arc::new(crate::terrain::resolve("train-00").unwrap());
        let gait = Gait::committed().unwrap();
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

    /// A standing pose whose hip is `d` m ahead of the left (stance) ankle, found by
    /// bisection on the left hip angle (`d` falls as the thigh swings forward).
    fn pose_with_hip_ahead(d: f64) -> [f64; biped::STATE_DIM] {
        let mut s = [0.0; biped::STATE_DIM];
        s[biped::Y] = 1.2;
        let hip = 3 + Leg::Left.joint(Joint::Hip);
        let ahead = |s: &[f64; biped::STATE_DIM]| {
            let k = Skeleton::new(&s[..NQ]);
            k.hip[0] - k.ankle[Leg::Left as usize][0]
        };
        let (mut lo, mut hi) = (-1.0, 1.0);
        for _ in 0..100 {
            s[hip] = 0.5 * (lo + hi);
            if ahead(&s) > d {
                lo = s[hip]
            } else {
                hi = s[hip]
            }
        }
        s[hip] = lo;
        assert!((ahead(&s) - d).abs() < 1e-9 && ahead(&s) >= d);
        s
    }

    fn state_switched(gait: Gait) -> Simbicon {
        let terrain = Arc::new(Terrain::generate(
            "flat start",
            0,
            crate::terrain::TerrainSpec::default(),
        ));
        Simbicon::new(gait, terrain)
    }

    #[test]
    fn state_0_ends_exactly_when_the_hip_passes_hip_ahead_and_the_torques_do_not_jump() {
        let gait = Gait::committed().unwrap();
        let ahead = gait.states[0]
            .hip_ahead
            .expect("the committed gait is state-switched");
        assert!(gait.blend > 0.0);
        let f = [0.0; crate::task::FEATURE_DIM];
        let act = |d: f64, time: f64| {
            let s = pose_with_hip_ahead(d);
            let mut c = state_switched(gait);
            let u = c.act(&left_stance(&s, &f, time));
            (c.fsm_state(), u)
        };
        // No clock: however long the state has lasted, only the hip's position counts.
        for time in [0.0, 0.2, 5.0] {
            assert_eq!(act(ahead - 0.02, time).0, 0);
            assert_eq!(act(ahead + 0.02, time).0, 1);
        }
        let (before, u0) = act(ahead - 1e-7, 0.0);
        let (after, u1) = act(ahead + 1e-7, 0.0);
        assert_eq!((before, after), (0, 1));
        for (a, b) in u0.iter().zip(&u1) {
            assert!(
                (a - b).abs() < 1e-2,
                "torques jump at the switch: {u0:?} vs {u1:?}"
            );
        }
        // Without the blend, the same switch moves the swing knee's torque by its gain
        // times the targets' difference.
        let hard = Gait { blend: 0.0, ..gait };
        let s = pose_with_hip_ahead(ahead - 1e-7);
        let c = state_switched(hard);
        let obs = left_stance(&s, &f, 0.0);
        let knee = Leg::Right.joint(Joint::Knee);
        let mut c1 = c.clone();
        c1.fsm = 1;
        let jump = c1.torques(&obs)[knee] - c.torques(&obs)[knee];
        let expected = gait.gains.knee.kp * (gait.states[1].swing_knee - gait.states[0].swing_knee);
        assert!(
            (jump - expected).abs() < 1e-6 * expected.abs(),
            "{jump} vs {expected}"
        );
    }

    #[test]
    fn the_blend_is_a_smoothstep_from_state_0_to_state_1() {
        let gait = Gait::committed().unwrap();
        let ahead = gait.states[0].hip_ahead.unwrap();
        let c = state_switched(gait);
        let [s0, s1] = gait.states;
        for (d, weight) in [
            (ahead - 2.0 * gait.blend, 0.0),
            (ahead - gait.blend, 0.0),
            (ahead - 0.75 * gait.blend, 0.15625),
            (ahead - 0.5 * gait.blend, 0.5),
            (ahead - 1e-12, 1.0),
        ] {
            let s = pose_with_hip_ahead(d);
            let t = c.targets(&Skeleton::new(&s[..NQ]));
            for (name, got, a, b) in [
                ("swing_hip", t.swing_hip, s0.swing_hip, s1.swing_hip),
                ("swing_knee", t.swing_knee, s0.swing_knee, s1.swing_knee),
                ("cd", t.cd, s0.cd, s1.cd),
                ("torso", t.torso, s0.torso, s1.torso),
            ] {
                let want = a + weight * (b - a);
                assert!(
                    (got - want).abs() < 1e-6,
                    "{name} at d = {d}: {got} vs {want}"
                );
            }
        }
    }
}
