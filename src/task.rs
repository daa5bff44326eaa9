//! The paper's task on top of the simulator: the 30-dimensional policy input, the
//! reward, the start state, and the success criterion (no fall, steady progress).
//!
//! # Features
//!
//! The policy's 30 inputs ([`FEATURE_NAMES`]): the hip's height above the ground below it;
//! the trunk angle; the 6 joint angles; the trunk's velocity x, y and angular velocity; the
//! 6 joint velocities; left and right foot contact (0/1); then positions relative to the
//! hip in world axes: left knee, right knee, left sole centre, right sole centre,
//! whole-body centre of mass (x and y each); last, the height of the lower sole above the
//! ground below it (input 29, which the configs hide: `ignored_features = [29]`).
//! Horizontal position never enters, so a policy cannot memorize a terrain. The paper's
//! count of 30 leaves room for 11 position numbers after the 19 state and contact entries;
//! which ones is ours.
//!
//! # Reward
//!
//! The paper's, per control step:
//!
//! ```text
//! r = −1e-4 |u|² − (v_x − 1.2)² − 10 (p_y − 1.5)²
//! ```
//!
//! with `u` the commanded torques (penalized before the motors' limits, so a fallen policy
//! that commands 10⁴ N·m scores accordingly), `v_x` the trunk's forward velocity and `p_y`
//! the height above the ground (below the hip) of a head point on the trunk's axis 0.60 m
//! above the hip. The SIMBICON model has no head and its hip stands at most 0.94 m high,
//! so no point of its body reaches the paper's 1.5 m; the head point sits where a head
//! would, and the demonstrator's jog holds it near 1.5 m.
//!
//! # Success
//!
//! A trial succeeds ([`SuccessCriterion`]) if for all 700 steps the walker has not fallen
//! — no non-foot link touched the ground, |trunk angle| ≤ 1 rad, the hip at least 0.5 m
//! above the ground — and kept progressing: from 1 s on, the trunk moved forward at least
//! 0.3 m over every 1 s window. A failed trial's reason is one of [`Failure`].

use serde::{Deserialize, Serialize};

use crate::biped::{self, ACTION_DIM, Action, NQ, STATE_DIM, Skeleton, State};
use crate::terrain::Terrain;

/// Length of the policy's input vector.
pub const FEATURE_DIM: usize = 30;
/// The policy's input, laid out as [`FEATURE_NAMES`].
pub type Features = [f64; FEATURE_DIM];

/// What each entry of [`Features`] is. Positions "rel. hip" are world-axis offsets
/// from the hip joint (so they carry the body's posture relative to gravity without
/// its horizontal position); heights are above the ground directly below.
pub const FEATURE_NAMES: [&str; FEATURE_DIM] = [
    "hip height above ground",
    "trunk angle",
    "left hip angle",
    "left knee angle",
    "left ankle angle",
    "right hip angle",
    "right knee angle",
    "right ankle angle",
    "trunk velocity x",
    "trunk velocity y",
    "trunk angular velocity",
    "left hip velocity",
    "left knee velocity",
    "left ankle velocity",
    "right hip velocity",
    "right knee velocity",
    "right ankle velocity",
    "left foot contact",
    "right foot contact",
    "left knee x rel. hip",
    "left knee y rel. hip",
    "right knee x rel. hip",
    "right knee y rel. hip",
    "left sole x rel. hip",
    "left sole y rel. hip",
    "right sole x rel. hip",
    "right sole y rel. hip",
    "centre of mass x rel. hip",
    "centre of mass y rel. hip",
    "lowest sole height above ground",
];

/// Computes the policy input from the state, the foot contacts and the terrain.
pub fn features(state: &State, foot_contact: [bool; 2], terrain: &Terrain) -> Features {
    let sk = Skeleton::new(&state[..NQ]);
    let [hx, hy] = sk.hip;
    let mut f = [0.0; FEATURE_DIM];
    f[0] = hy - terrain.height(hx);
    f[1..8].copy_from_slice(&state[biped::ANGLE..NQ]);
    f[8..17].copy_from_slice(&state[NQ..STATE_DIM]);
    f[17] = f64::from(u8::from(foot_contact[0]));
    f[18] = f64::from(u8::from(foot_contact[1]));
    let rel = |p: [f64; 2]| [p[0] - hx, p[1] - hy];
    let points = [sk.knee[0], sk.knee[1], sk.sole[0], sk.sole[1], sk.com];
    for (k, p) in points.into_iter().enumerate() {
        let [dx, dy] = rel(p);
        f[19 + 2 * k] = dx;
        f[20 + 2 * k] = dy;
    }
    f[29] = sk
        .sole
        .iter()
        .map(|p| p[1] - terrain.height(p[0]))
        .fold(f64::INFINITY, f64::min);
    f
}

/// The reward's targets and weights, and the return built from it: the paper's by
/// default, with two departures as options ([`TorqueTerm::Clamped`] and
/// [`RewardConfig::failure_aware`]). A config that sets neither serializes exactly as
/// before, so caches keyed by it stay valid.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RewardConfig {
    /// Target forward speed of the hip, m/s.
    pub target_speed: f64,
    /// Target height of the head point ([`biped::HEAD_HEIGHT`]) above the ground, m.
    pub target_height: f64,
    pub torque_weight: f64,
    pub speed_weight: f64,
    pub height_weight: f64,
    /// Which torque the torque term penalizes.
    #[serde(skip_serializing_if = "TorqueTerm::is_commanded")]
    pub torque: TorqueTerm,
    /// The failure-aware return: from the success criterion's first failure (a fall, or
    /// no progress) every remaining step costs [`Self::failure_cost`] instead of its own
    /// reward, whatever the controller does after it. The paper's return charges a fallen
    /// walker only its limp body's height error and what it commands, and a walker that
    /// stops only the speed error: standing still outscores walking.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub failure_aware: bool,
    /// The cost per step after a failure, with [`Self::failure_aware`]: by default what a
    /// limp fallen body costs per step under the paper's reward (`bench reward`).
    #[serde(skip_serializing_if = "is_default_failure_cost")]
    pub failure_cost: f64,
}

/// The torque the reward penalizes.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TorqueTerm {
    /// The command, before the motors' limits (the paper's): a fallen network that
    /// commands 10⁴ N·m is charged for all of it.
    #[default]
    Commanded,
    /// The command clamped to the motors' limits ([`biped::TORQUE_LIMITS`]), what the
    /// motors can apply and what SIMBICON's own commands already are.
    Clamped,
}

impl TorqueTerm {
    fn is_commanded(&self) -> bool {
        *self == TorqueTerm::Commanded
    }
}

/// [`RewardConfig::failure_cost`]'s default: what a limp fallen body costs per step under
/// the paper's reward, 20.83 over the 50 trials of `bench reward --controller limp --set
/// train` (no torque; experiments/results/README.md#reward-breakdown).
pub const LIMP_FALL_COST: f64 = 20.8;

fn is_default_failure_cost(c: &f64) -> bool {
    *c == LIMP_FALL_COST
}

impl Default for RewardConfig {
    fn default() -> Self {
        Self {
            target_speed: 1.2,
            target_height: 1.5,
            torque_weight: 1e-4,
            speed_weight: 1.0,
            height_weight: 10.0,
            torque: TorqueTerm::Commanded,
            failure_aware: false,
            failure_cost: LIMP_FALL_COST,
        }
    }
}

impl RewardConfig {
    /// Checks every value before any work.
    pub fn validate(&self) -> anyhow::Result<()> {
        for (name, v) in [
            ("target_speed", self.target_speed),
            ("target_height", self.target_height),
        ] {
            anyhow::ensure!(v.is_finite(), "reward.{name} must be finite, got {v}");
        }
        for (name, v) in [
            ("torque_weight", self.torque_weight),
            ("speed_weight", self.speed_weight),
            ("height_weight", self.height_weight),
            ("failure_cost", self.failure_cost),
        ] {
            anyhow::ensure!(
                v.is_finite() && v >= 0.0,
                "reward.{name} must be finite and at least 0, got {v}"
            );
        }
        Ok(())
    }

    /// Whether this is the paper's return exactly.
    pub fn is_paper(&self) -> bool {
        *self == RewardConfig::default()
    }

    /// A short name for logs and reports: `paper`, or the departures joined by `+`.
    pub fn name(&self) -> String {
        let mut parts = Vec::new();
        if self.failure_aware {
            parts.push(format!("failure-aware({})", self.failure_cost));
        }
        if self.torque == TorqueTerm::Clamped {
            parts.push("clamped-torque".to_string());
        }
        let weights = RewardConfig {
            torque: TorqueTerm::Commanded,
            failure_aware: false,
            failure_cost: LIMP_FALL_COST,
            ..*self
        };
        if !weights.is_paper() {
            parts.push("weights".to_string());
        }
        if parts.is_empty() {
            "paper".to_string()
        } else {
            parts.join("+")
        }
    }

    /// The penalized torque of joint `i` for command `u`.
    pub fn penalized_torque(&self, i: usize, u: f64) -> f64 {
        match self.torque {
            TorqueTerm::Commanded => u,
            TorqueTerm::Clamped => {
                let limit = biped::torque_limit(i);
                u.clamp(-limit, limit)
            }
        }
    }

    /// The step's reward once the trial has failed (`failed`): the fixed failure cost
    /// under the failure-aware return, else `own`.
    pub fn after(&self, failed: bool, own: f64) -> f64 {
        if failed && self.failure_aware {
            -self.failure_cost
        } else {
            own
        }
    }
}

/// The reward's three terms at one step, each as a cost (the reward is minus their sum).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct RewardTerms {
    pub torque: f64,
    pub speed: f64,
    pub height: f64,
}

impl RewardTerms {
    pub fn cost(&self) -> f64 {
        self.torque + self.speed + self.height
    }
}

/// The reward's terms at one step (before any failure's replacement).
pub fn reward_terms(
    config: &RewardConfig,
    state: &State,
    action: &Action,
    terrain: &Terrain,
) -> RewardTerms {
    let torque_sq: f64 = action
        .iter()
        .enumerate()
        .map(|(i, &u)| config.penalized_torque(i, u).powi(2))
        .sum();
    let vx = state[NQ + biped::X];
    let py = head_height(state, terrain);
    RewardTerms {
        torque: config.torque_weight * torque_sq,
        speed: config.speed_weight * (vx - config.target_speed).powi(2),
        height: config.height_weight * (py - config.target_height).powi(2),
    }
}

/// The reward's second-order expansion about `(x, u)`, as DDP and mirror-descent GPS's
/// C-step use it: `r(x + δx, u + δu) ≈ r + rxᵀδx + ruᵀδu + ½ δxᵀ rxx δx + ½ δuᵀ ruu δu`.
/// Exact in the torque and speed terms (flat in a torque past its limit when the clamped
/// torque is penalized); Gauss–Newton in the height term, whose gradient is central
/// differences of the kinematics (`p_y` depends on the positions alone, so the
/// velocities' columns are zero).
#[derive(Debug, Clone)]
pub struct RewardExpansion {
    pub rx: nalgebra::DVector<f64>,
    pub ru: nalgebra::DVector<f64>,
    pub rxx: nalgebra::DMatrix<f64>,
    pub ruu: nalgebra::DMatrix<f64>,
}

/// The central differences' step for `∂p_y/∂q`.
const HEIGHT_GRADIENT_STEP: f64 = 1e-7;

pub fn reward_expansion(
    config: &RewardConfig,
    state: &State,
    action: &Action,
    terrain: &Terrain,
) -> RewardExpansion {
    use nalgebra::{DMatrix, DVector};
    let w = config;
    let py = head_height(state, terrain);
    let mut grad_py = DVector::zeros(STATE_DIM);
    for j in 0..NQ {
        let (mut plus, mut minus) = (*state, *state);
        plus[j] += HEIGHT_GRADIENT_STEP;
        minus[j] -= HEIGHT_GRADIENT_STEP;
        grad_py[j] = (head_height(&plus, terrain) - head_height(&minus, terrain))
            / (2.0 * HEIGHT_GRADIENT_STEP);
    }
    let mut e_vx = DVector::zeros(STATE_DIM);
    e_vx[NQ + biped::X] = 1.0;
    let vx_err = state[NQ + biped::X] - w.target_speed;
    let py_err = py - w.target_height;
    let rx = -2.0 * w.speed_weight * vx_err * &e_vx - 2.0 * w.height_weight * py_err * &grad_py;
    let rxx = -2.0 * w.speed_weight * &e_vx * e_vx.transpose()
        - 2.0 * w.height_weight * &grad_py * grad_py.transpose();
    let u = DVector::from_column_slice(action);
    let mut ru = -2.0 * w.torque_weight * u;
    let mut ruu = DMatrix::identity(ACTION_DIM, ACTION_DIM) * (-2.0 * w.torque_weight);
    for i in 0..ACTION_DIM {
        if w.penalized_torque(i, action[i]) != action[i] {
            ru[i] = 0.0;
            ruu[(i, i)] = 0.0;
        }
    }
    RewardExpansion { rx, ru, rxx, ruu }
}

/// The reward's `p_y`: height of the head point above the ground below the hip.
pub fn head_height(state: &State, terrain: &Terrain) -> f64 {
    let sk = Skeleton::new(&state[..NQ]);
    sk.head[1] - terrain.height(sk.hip[0])
}

/// Height of the hip joint above the ground below it.
pub fn hip_height(state: &State, terrain: &Terrain) -> f64 {
    let [x, y] = Skeleton::new(&state[..NQ]).hip;
    y - terrain.height(x)
}

/// `r(x, u) = −1e-4 |u|² − (v_x − 1.2)² − 10 (p_y − 1.5)²`, for the commanded torques
/// (or the clamped ones, [`TorqueTerm::Clamped`]), with `v_x` the trunk's forward
/// velocity.
pub fn reward(config: &RewardConfig, state: &State, action: &Action, terrain: &Terrain) -> f64 {
    // `−(w·x)` is `(−w)·x` exactly, so this is the paper's formula bit for bit.
    let t = reward_terms(config, state, action, terrain);
    -t.torque - t.speed - t.height
}

/// Why a trial failed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Failure {
    /// A link other than a foot touched the ground.
    BodyContact,
    /// The trunk tilted past the limit.
    TrunkTilt,
    /// The hip came too close to the ground.
    HipTooLow,
    /// The hip advanced less than the required distance over the last window.
    NoProgress,
}

/// The paper's criterion made precise: a trial succeeds if, for all of its steps, the
/// walker has not fallen (no non-foot contact, |trunk angle| ≤ `max_trunk_angle`, hip
/// at least `min_hip_height` above the ground) and keeps progressing (from
/// `progress_window` seconds on, the hip moved forward at least `min_progress` metres
/// over every window of that length).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SuccessCriterion {
    pub max_trunk_angle: f64,
    pub min_hip_height: f64,
    pub progress_window: f64,
    pub min_progress: f64,
}

impl Default for SuccessCriterion {
    fn default() -> Self {
        Self {
            max_trunk_angle: 1.0,
            min_hip_height: 0.5,
            progress_window: 1.0,
            min_progress: 0.3,
        }
    }
}

impl SuccessCriterion {
    /// Checks whether the walker has fallen in `state` (after a step with `body_contact`).
    pub fn fall(&self, state: &State, body_contact: bool, terrain: &Terrain) -> Option<Failure> {
        if body_contact {
            Some(Failure::BodyContact)
        } else if state[biped::ANGLE].abs() > self.max_trunk_angle {
            Some(Failure::TrunkTilt)
        } else if hip_height(state, terrain) < self.min_hip_height {
            Some(Failure::HipTooLow)
        } else {
            None
        }
    }

    /// Checks progress at step `t` (states `0..=t` recorded), with `dt` s per step.
    pub fn stalled(&self, states: &[State], dt: f64) -> bool {
        let window = (self.progress_window / dt).round() as usize;
        let t = states.len() - 1;
        t >= window && states[t][biped::X] - states[t - window][biped::X] < self.min_progress
    }

    /// The failure, if any, at the last of `states` (reached by a step with
    /// `body_contact`): a fall, or too little progress over the last window. What every
    /// rollout checks after every step.
    pub fn failure(
        &self,
        states: &[State],
        body_contact: bool,
        terrain: &Terrain,
        dt: f64,
    ) -> Option<Failure> {
        let state = states.last().expect("at least the start state");
        self.fall(state, body_contact, terrain)
            .or_else(|| self.stalled(states, dt).then_some(Failure::NoProgress))
    }

    /// The first failure of a recorded trial and the step it happened at:
    /// `body_contacts[t]` says whether step `t` (from `states[t]` to `states[t + 1]`)
    /// touched the ground with anything but a foot.
    pub fn judge(
        &self,
        states: &[State],
        body_contacts: &[bool],
        terrain: &Terrain,
        dt: f64,
    ) -> Option<(Failure, usize)> {
        (1..states.len()).find_map(|t| {
            self.failure(&states[..=t], body_contacts[t - 1], terrain, dt)
                .map(|f| (f, t))
        })
    }
}

/// The state every trial starts from: the demonstrator's jog, caught mid-stride on
/// the flat run-up (left foot in stance, right leg swinging forward), lifted so that
/// the stance sole rests on the ground.
pub fn initial_state(terrain: &Terrain) -> State {
    let mut s = [0.0; STATE_DIM];
    let q = [
        0.0, 0.0, 0.0, // trunk x, y, angle
        0.05, -0.05, -0.05, // left hip, knee, ankle (stance)
        0.35, -1.0, 0.2, // right hip, knee, ankle (swing)
    ];
    s[..NQ].copy_from_slice(&q);
    s[NQ] = 1.1;
    let sk = Skeleton::new(&q);
    let lowest = sk.heel[0][1].min(sk.toe[0][1]);
    s[biped::Y] = terrain.height(sk.hip[0]) - lowest + 0.002;
    s
}

/// Zero torques, for tests and baselines.
pub const ZERO_ACTION: Action = [0.0; ACTION_DIM];

#[cfg(test)]
mod tests {
    use super::*;
    use crate::terrain::{Segment, TerrainSpec};

    #[test]
    fn the_reward_expansion_is_the_rewards_derivatives() {
        // Torque and speed exactly (quadratic terms), by central differences of the
        // reward itself; the height term's gradient too. A torque past its limit is
        // flat under the clamped term and not under the commanded one.
        let terrain = Terrain::generate("expansion-test", 5, TerrainSpec::default());
        let mut state = initial_state(&terrain);
        state[NQ] = 0.9;
        state[2] += 0.05;
        let action: Action = [120.0, -600.0, 30.0, -20.0, 90.0, 250.0];
        for torque in [TorqueTerm::Commanded, TorqueTerm::Clamped] {
            let config = RewardConfig {
                torque,
                ..RewardConfig::default()
            };
            let e = reward_expansion(&config, &state, &action, &terrain);
            let h = 1e-5;
            for i in 0..ACTION_DIM {
                let (mut up, mut down) = (action, action);
                up[i] += h;
                down[i] -= h;
                let r = |u: &Action| reward(&config, &state, u, &terrain);
                let fd = (r(&up) - r(&down)) / (2.0 * h);
                let fd2 = (r(&up) - 2.0 * r(&action) + r(&down)) / (h * h);
                assert!(
                    (e.ru[i] - fd).abs() < 1e-6,
                    "{torque:?} u{i}: {} vs {fd}",
                    e.ru[i]
                );
                assert!(
                    (e.ruu[(i, i)] - fd2).abs() < 1e-4,
                    "{torque:?} u{i}: {} vs {fd2}",
                    e.ruu[(i, i)]
                );
            }
            for j in 0..STATE_DIM {
                let (mut up, mut down) = (state, state);
                up[j] += h;
                down[j] -= h;
                let r = |x: &State| reward(&config, x, &action, &terrain);
                let fd = (r(&up) - r(&down)) / (2.0 * h);
                assert!(
                    (e.rx[j] - fd).abs() < 1e-5 * fd.abs().max(1.0),
                    "x{j}: {} vs {fd}",
                    e.rx[j]
                );
            }
            // Joint 1's command, −600 N·m, is past its limit.
            let flat = e.ru[1] == 0.0 && e.ruu[(1, 1)] == 0.0;
            assert_eq!(flat, torque == TorqueTerm::Clamped, "{torque:?}");
        }
    }

    /// Flat ground at height 0 from x = −2 m to 21.5 m.
    fn flat() -> Terrain {
        let segments = vec![
            Segment {
                length: 1.0,
                slope_deg: 0.0,
            };
            20
        ];
        Terrain::from_parts("flat".into(), 0, 1.5, segments).unwrap()
    }

    /// An upright walker whose trunk centre is at (`x(t)`, `y(t)`), tilted `angle(t)`,
    /// at every step of a 3 s trial, and no body contact.
    fn trial(
        x: impl Fn(f64) -> f64,
        y: impl Fn(f64) -> f64,
        angle: impl Fn(f64) -> f64,
    ) -> (Vec<State>, Vec<bool>) {
        let dt = 0.01;
        let states: Vec<State> = (0..=300)
            .map(|t| {
                let time = t as f64 * dt;
                let mut s = [0.0; STATE_DIM];
                s[biped::X] = x(time);
                s[biped::Y] = y(time);
                s[biped::ANGLE] = angle(time);
                s
            })
            .collect();
        let contacts = vec![false; states.len() - 1];
        (states, contacts)
    }

    #[test]
    fn each_branch_of_the_success_criterion_on_hand_made_trials() {
        let (terrain, c, dt) = (flat(), SuccessCriterion::default(), 0.01);
        // Upright, hip 0.86 m above the ground, 1 m/s: a success.
        let walk = trial(|t| t, |_| 1.1, |_| 0.0);
        assert_eq!(c.judge(&walk.0, &walk.1, &terrain, dt), None);
        // A knee touches the ground at step 120.
        let mut contact = walk.clone();
        contact.1[119] = true;
        assert_eq!(
            c.judge(&contact.0, &contact.1, &terrain, dt),
            Some((Failure::BodyContact, 120))
        );
        // The trunk tilts from 0.3 rad to 1.2 rad (past the 1 rad limit) after 1.505 s.
        let tilt = trial(|t| t, |_| 1.1, |t| if t > 1.505 { 1.2 } else { 0.3 });
        assert_eq!(
            c.judge(&tilt.0, &tilt.1, &terrain, dt),
            Some((Failure::TrunkTilt, 151))
        );
        // The hip sinks below 0.5 m: trunk centre at 1.1 − 0.19 t, the hip 0.24 m below
        // it, so after t = 0.36 / 0.19 = 1.895 s.
        let sink = trial(|t| t, |t| 1.1 - 0.19 * t, |_| 0.0);
        let (failure, step) = c.judge(&sink.0, &sink.1, &terrain, dt).unwrap();
        assert_eq!(failure, Failure::HipTooLow);
        assert_eq!(step, 190, "{}", hip_height(&sink.0[step], &terrain));
        // 0.25 m/s: each 1 s window advances 0.25 < 0.3 m, first judged at 1 s.
        let slow = trial(|t| 0.25 * t, |_| 1.1, |_| 0.0);
        assert_eq!(
            c.judge(&slow.0, &slow.1, &terrain, dt),
            Some((Failure::NoProgress, 100))
        );
        // Stopping after 2 s of walking is caught one window later.
        let stop = trial(|t| t.min(2.0), |_| 1.1, |_| 0.0);
        let (failure, step) = c.judge(&stop.0, &stop.1, &terrain, dt).unwrap();
        assert_eq!(failure, Failure::NoProgress);
        assert!((270..=272).contains(&step), "{step}");
        // Standing still, tilted and low: the tilt is named first, before the hip, and
        // the fall before the stall; body contact before any of them.
        let mut all = trial(|_| 0.0, |_| 0.5, |_| 1.5);
        assert_eq!(
            c.judge(&all.0, &all.1, &terrain, dt),
            Some((Failure::TrunkTilt, 1))
        );
        all.1[0] = true;
        assert_eq!(
            c.judge(&all.0, &all.1, &terrain, dt),
            Some((Failure::BodyContact, 1))
        );
    }

    #[test]
    fn reward_matches_the_paper_formula_by_hand() {
        let terrain = Terrain::generate("t", 1, TerrainSpec::default());
        let mut s = [0.0; STATE_DIM];
        s[biped::Y] = 1.1;
        s[NQ] = 1.0;
        let u = [10.0, -20.0, 0.0, 5.0, 0.0, 1.0];
        let py = 1.1 - 0.24 + biped::HEAD_HEIGHT; // upright trunk on the flat run-up
        let expected = -1e-4 * (100.0 + 400.0 + 25.0 + 1.0)
            - (1.0f64 - 1.2).powi(2)
            - 10.0 * (py - 1.5f64).powi(2);
        let r = reward(&RewardConfig::default(), &s, &u, &terrain);
        assert!((r - expected).abs() < 1e-12, "{r} vs {expected}");
    }

    #[test]
    fn features_have_the_documented_layout() {
        let terrain = Terrain::generate("t", 1, TerrainSpec::default());
        let s = initial_state(&terrain);
        let f = features(&s, [true, false], &terrain);
        assert_eq!(f.len(), FEATURE_NAMES.len());
        assert!((f[0] - (s[biped::Y] - 0.24)).abs() < 1e-12);
        assert_eq!(&f[1..8], &s[2..9]);
        assert_eq!(&f[8..17], &s[9..18]);
        assert_eq!((f[17], f[18]), (1.0, 0.0));
        // The stance sole rests on the ground; its offset from the hip is the leg.
        assert!(f[29].abs() < 0.01, "sole clearance {}", f[29]);
        assert!(
            (f[24] + f[0]).abs() < 0.02,
            "left sole {} below a hip {} high",
            f[24],
            f[0]
        );
        // Horizontal position does not enter: shifting x on flat ground changes nothing.
        let mut shifted = s;
        shifted[biped::X] += 0.3;
        let g = features(&shifted, [true, false], &terrain);
        assert!(
            g.iter().zip(&f).all(|(a, b)| (a - b).abs() < 1e-12),
            "{g:?} vs {f:?}"
        );
    }
}
