//! DDP on the biped. The state is the simulator's 18 numbers; the dynamics are the
//! noise-free simulator step, differentiated by central finite differences from
//! restored snapshots (in parallel over time steps), and the reward is the task's,
//! expanded to second order with a Gauss–Newton Hessian (exact for its squared speed
//! and torque terms).
//!
//! Open loop, a walker is unstable, and a linearization through switching contacts is
//! a poor guide over 700 steps. So DDP's action is a torque *offset* `v_t` on top of the
//! demonstrator's own feedback ([`BaseLaw`]): by default SIMBICON itself,
//! `u = S(x_{1:t}) + v_t`, its state machine switching on the trajectory, so that at
//! `v = 0` it replays the demonstration and under motor noise its touchdowns move with
//! the trajectory's; or, as first built, SIMBICON's feedback linearized once along the
//! demonstration, `u = v_t + K^s_t (x − x̄_t)` ([`BaseFeedback`]). Either way the closed
//! loop DDP differentiates (the machine frozen at each step) is stable.
//!
//! # Why it is built this way
//!
//! - **Dynamics derivatives by finite differences** through the rapier step, from the
//!   snapshot of every step of the nominal trajectory (48 perturbed steps per time step,
//!   in parallel). The steps are coarse on purpose (0.01 in the state, 5 N·m in the
//!   torques): with 1e-6 a contact switching inside the perturbation gives derivatives of
//!   10⁵ and DDP's steps go nowhere (on `train-00`: 6 iterations reached −4836 from −7748),
//!   with 1e-2 the same 3 iterations reach −1743.
//! - **DDP acts on top of the demonstrator.** Open loop a walker is unstable and the value
//!   function of the linearized model explodes over 700 steps; DDP's action is a torque
//!   offset `v` on top of SIMBICON, `u = S(x_{1:t}) + v_t` (`ddp.base = "demonstrator"`, the
//!   default), differentiated with the machine frozen at each step: a closed loop that is
//!   stable. The first version added the offsets to SIMBICON's feedback *linearized once
//!   along the demonstration*, `u = v_t + K^s_t (x − x̄_t)` (`--base linearized`); that law
//!   is indexed by time, and when motor noise moves a sample's touchdowns, it keeps
//!   applying the old stance's feedback. Measured on `train-08` with a throwaway probe: the linearized law's *mean* under motor noise walks 30 of
//!   80 trials, its samples without motor noise 79 of 80 — the Gaussian's own noise is not
//!   the problem, the drift of the phase is. Re-indexing that law by SIMBICON's phase made
//!   it worse (4–14 of 80): DDP's nominal no longer switches where SIMBICON would.
//!   On SIMBICON itself the samples walk as often as SIMBICON does.
//! - **The line search keeps the law robust**: a step is accepted only if the noise-free
//!   return rises *and*, over 32 trials under motor noise (fresh noise every iteration,
//!   the current law rescored with it), the mean return rises without losing a
//!   successful trial. The noise-free return is checked first, so the 32 trials run
//!   only for steps that pass it: on the training terrains, where DDP accepts no step,
//!   that is most of DDP's cost saved. The distribution is exactly the last accepted
//!   feedback law, and with no step accepted it is SIMBICON plus DDP's maximum-entropy
//!   noise Σ_t.
//!
//! What DDP's samples walk on each training terrain, and the alternatives measured
//! (least-squares dynamics, the linearized base, the noisy score turned off), are in
//! `experiments/results/README.md`.

mod base;
mod dynamics;
mod pipeline;
mod prior;
mod problem;
mod steps;

pub use base::{Base, BaseFeedback, BaseLaw};
pub use pipeline::{
    ALGORITHM_VERSION, DdpSettings, Optimized, adapt, cached_distribution,
    cached_distribution_unless_busy, cached_guiding_samples, guiding_samples, mean_trajectory,
    optimize, policy_distance,
};
pub use prior::{ActionPrior, PolicyPrior};
pub use problem::{BipedProblem, DynamicsModel};
pub use steps::Steps;

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use super::*;
    use crate::biped::{ACTION_DIM, Action, STATE_DIM};
    use crate::ddp::{LinearGaussian, Matrix, Vector};
    use crate::rollout::RolloutConfig;
    use crate::simulator::SimConfig;
    use crate::task::{Features, RewardConfig};
    use crate::terrain::Terrain;

    /// A policy whose mean is one fixed torque vector.
    struct Constant(Action);

    impl ActionPrior for Constant {
        fn initial_memory(&self) -> Vector {
            Vector::zeros(0)
        }
        fn mean(&self, _: &Features, _: &mut Vector) -> Action {
            self.0
        }
        fn torque_std(&self) -> Action {
            [10.0; ACTION_DIM]
        }
    }

    const HORIZON: usize = 60;

    fn short_problem() -> (Arc<Terrain>, crate::simbicon::Gait, DdpSettings) {
        let terrain = Arc::new(crate::terrain::resolve("train-00").unwrap());
        let mut settings = DdpSettings {
            robust_trials: 0,
            ..DdpSettings::default()
        };
        settings.solver.iterations = 3;
        (
            terrain,
            crate::simbicon::Gait::committed().unwrap(),
            settings,
        )
    }

    fn adapted(dist: &LinearGaussian, prior: Option<PolicyPrior>) -> LinearGaussian {
        let (terrain, gait, settings) = short_problem();
        let reward = RewardConfig::default();
        adapt(
            dist,
            &terrain,
            gait,
            SimConfig::default(),
            reward,
            &settings,
            prior,
            |_| {},
        )
        .unwrap()
        .dist
    }

    fn distance_to(dist: &LinearGaussian, policy: &Constant) -> f64 {
        let (terrain, _, _) = short_problem();
        let rollout = RolloutConfig {
            steps: HORIZON,
            ..RolloutConfig::default()
        };
        policy_distance(dist, &terrain, &SimConfig::default(), &rollout, policy).unwrap()
    }

    fn start() -> LinearGaussian {
        let (terrain, gait, settings) = short_problem();
        let reward = RewardConfig::default();
        optimize(
            &terrain,
            gait,
            SimConfig::default(),
            reward,
            HORIZON,
            &settings,
            |_| {},
        )
        .unwrap()
        .dist
    }

    #[test]
    fn with_a_zero_weight_the_policy_term_leaves_ddp_exactly_as_it_is() {
        let dist = start();
        let prior = PolicyPrior {
            policy: Arc::new(Constant([40.0, -30.0, 20.0, -10.0, 30.0, -40.0])),
            weight: 0.0,
        };
        assert_eq!(adapted(&dist, Some(prior)), adapted(&dist, None));
    }

    #[test]
    fn with_a_positive_weight_ddp_moves_its_torques_toward_the_policys() {
        let dist = start();
        let policy = Constant([40.0, -30.0, 20.0, -10.0, 30.0, -40.0]);
        let target = Arc::new(Constant(policy.0));
        let plain = distance_to(&adapted(&dist, None), &policy);
        let distances: Vec<f64> = [0.3, 3.0]
            .iter()
            .map(|&weight| {
                let prior = PolicyPrior {
                    policy: target.clone(),
                    weight,
                };
                distance_to(&adapted(&dist, Some(prior)), &policy)
            })
            .collect();
        assert!(
            distances.iter().all(|&d| d < 0.95 * plain),
            "distance without the term {plain:.2} N·m, with λ = 0.3 and 3: {distances:?}"
        );
    }

    #[test]
    fn torque_distribution_adds_the_base_feedback_exactly() {
        let terrain = Arc::new(crate::terrain::resolve("train-00").unwrap());
        let mut p = BipedProblem::new(terrain, SimConfig::default(), RewardConfig::default(), 2);
        let base_x: Vec<Vector> = (0..2)
            .map(|t| Vector::from_fn(STATE_DIM, |i, _| (i + t) as f64 * 0.1))
            .collect();
        let base_k: Vec<Matrix> = (0..2)
            .map(|t| {
                Matrix::from_fn(ACTION_DIM, STATE_DIM, |i, j| {
                    ((i * 7 + j * 3 + t) % 5) as f64 - 2.0
                })
            })
            .collect();
        p.base = Base::Linearized(BaseFeedback {
            states: base_x.clone(),
            gains: base_k.clone(),
        });
        let offsets = LinearGaussian {
            state_dim: STATE_DIM,
            action_dim: ACTION_DIM,
            states: (0..2).map(|t| vec![0.3 * t as f64; STATE_DIM]).collect(),
            actions: (0..2).map(|t| vec![1.0 + t as f64; ACTION_DIM]).collect(),
            gains: (0..2)
                .map(|t| {
                    (0..ACTION_DIM * STATE_DIM)
                        .map(|k| (k % 4) as f64 * 0.5 - t as f64)
                        .collect()
                })
                .collect(),
            cov_chol: (0..2)
                .map(|_| {
                    (0..36)
                        .map(|k| if k % 7 == 0 { 1.0 } else { 0.0 })
                        .collect()
                })
                .collect(),
            demonstrator: None,
        };
        // The nominal torques: the offset law plus the base feedback at the nominal state.
        let nominal: Vec<Vector> = (0..2)
            .map(|t| {
                let x_hat = Vector::from_column_slice(&offsets.states[t]);
                Vector::from_column_slice(&offsets.actions[t]) + &base_k[t] * (&x_hat - &base_x[t])
            })
            .collect();
        let torques = p.torque_distribution(offsets.clone(), &nominal);
        let x: Vec<f64> = (0..STATE_DIM).map(|i| (i as f64).sin()).collect();
        for t in 0..2 {
            let xv = Vector::from_column_slice(&x);
            // u = v(x) + K^s (x − x̄), computed directly.
            let direct = offsets.mean(t, &x) + &base_k[t] * (&xv - &base_x[t]);
            assert!((torques.mean(t, &x) - direct).amax() < 1e-12);
            assert_eq!(torques.mean(t, &offsets.states[t]), nominal[t]);
        }
    }

    #[test]
    fn the_interpolated_line_search_at_alpha_zero_is_the_incumbent_law_under_noise() {
        use crate::ddp::{Feedback, LineSearch, Problem, backward_pass};
        // One backward pass around SIMBICON's first 60 steps, from the open-loop
        // incumbent (solve's start): with the whole law interpolated, α = 0 gives the
        // incumbent's noisy trials bit for bit; with the new feedback at full strength it
        // does not, so a shrinking step never returns to the incumbent.
        let (terrain, gait, settings) = short_problem();
        let mut problem = BipedProblem::new(
            terrain.clone(),
            SimConfig::default(),
            RewardConfig::default(),
            HORIZON,
        )
        .with_settings(&settings);
        let demo = problem
            .demonstration(crate::simbicon::Simbicon::new(gait, terrain))
            .unwrap();
        let gains = backward_pass(
            &problem.linearize(&demo).unwrap(),
            &problem.quadratize(&demo),
            1e-4,
        )
        .unwrap();
        let incumbent = vec![Matrix::zeros(ACTION_DIM, STATE_DIM); HORIZON];
        let no_step = vec![Vector::zeros(ACTION_DIM); HORIZON];
        let trials = |g: &[Matrix], k: &[Vector]| {
            let law = Feedback {
                states: &demo.states,
                actions: &demo.actions,
                k,
                gains: g,
                alpha: 0.0,
            };
            problem.noisy_rollouts(&law, 3, 99).unwrap()
        };
        let before = trials(&incumbent, &no_step);
        let at_zero = LineSearch::Interpolated.gains(&incumbent, &gains.gains, 0.0);
        assert_eq!(trials(&at_zero, &gains.k), before);
        let full = LineSearch::FullFeedback.gains(&incumbent, &gains.gains, 0.0);
        assert_ne!(trials(&full, &gains.k)[0].states, before[0].states);
        // At α = 1 the two agree: the new law itself.
        assert_eq!(
            LineSearch::Interpolated.gains(&incumbent, &gains.gains, 1.0),
            gains.gains
        );
    }

    #[test]
    fn a_candidates_score_stops_early_only_where_the_full_score_rejects_it() {
        use crate::ddp::{Feedback, Problem, Score};
        // The demonstration's law under the default motor noise walks 31 of its 32
        // scoring trials on train-00: a mix, so that stopping early is exercised.
        let (problem, demo) = BipedProblem::on_terrain("train-00").unwrap();
        let no_step = vec![Vector::zeros(ACTION_DIM); demo.actions.len()];
        let open_loop = vec![Matrix::zeros(ACTION_DIM, STATE_DIM); demo.actions.len()];
        let law = Feedback {
            states: &demo.states,
            actions: &demo.actions,
            k: &no_step,
            gains: &open_loop,
            alpha: 0.0,
        };
        let full = problem.score(&law, &demo, 0).unwrap();
        let n = problem.robust_trials;
        assert!(0 < full.successes && full.successes < n, "{full:?}");
        let early = |to_beat: Score| {
            let v = problem.score_if_better(&law, &demo, 0, &to_beat).unwrap();
            // A rejection by failures alone stops early; an acceptance ran every trial.
            assert!(v.complete || !v.better);
            v.better.then_some(v.score)
        };
        let below = |successes| Score {
            value: full.value - 1.0,
            successes,
        };
        // Accepted: the full score itself, bit for bit.
        assert_eq!(early(below(full.successes)), Some(full));
        assert_eq!(early(below(0)), Some(full));
        // One success short: rejected by its failures alone, as soon as they show.
        assert_eq!(early(below(full.successes + 1)), None);
        assert_eq!(early(below(n)), None);
        // Enough successes but no higher value: rejected on the value.
        assert_eq!(
            early(Score {
                value: full.value,
                ..full
            }),
            None
        );
    }
}
