//! `gps_biped._core`: the project's simulator, rollout and evaluation protocol for
//! Python. The Gymnasium environment (`gps_biped.env`) steps a [`Trial`]; `evaluate`
//! runs `eval`'s protocol with a Python policy choosing the torques.
//!
//! Every step goes through the crate's own [`Episode`], the code every Rust controller
//! rolls out through, so a trajectory driven from Python is the Rust rollout's, step
//! for step. The physics runs with the GIL released, so threads step environments on
//! every core.

use std::sync::Arc;

use anyhow::{Context, Result, bail};
use gps_biped::biped::{ACTION_DIM, Action};
use gps_biped::evaluation;
use gps_biped::policy::{InferencePolicy, Policy as RustPolicy};
use gps_biped::rollout::{Controller, Episode, Observation, RolloutConfig, run_trial};
use gps_biped::simulator::{SimConfig, Simulator};
use gps_biped::task::{self, FEATURE_DIM};
use gps_biped::terrain::{Terrain, TerrainSpec};
use numpy::{PyArray1, PyArray2, PyArray3, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2};
use pyo3::prelude::*;

/// A Rust error as Python's `ValueError`, with its chain of causes and no backtrace.
fn value_error(e: anyhow::Error) -> PyErr {
    pyo3::exceptions::PyValueError::new_err(format!("{e:#}"))
}

mod embedded {
    include!(concat!(env!("OUT_DIR"), "/terrains.rs"));
}

/// A terrain by name: one of the fixed ones (`train-00` … `test-09`, embedded in the
/// package) or the path of a terrain file.
fn named_terrain(name: &str) -> Result<Arc<Terrain>> {
    if let Some((_, text)) = embedded::FIXED.iter().find(|(n, _)| *n == name) {
        return Ok(Arc::new(
            Terrain::from_json(text).with_context(|| format!("fixed terrain {name}"))?,
        ));
    }
    let path = std::path::Path::new(name);
    if path.is_file() {
        return Ok(Arc::new(Terrain::load(path)?));
    }
    bail!(
        "unknown terrain '{name}': not a file, and not one of the fixed terrains \
         train-00..train-09, val-00..val-09, test-00..test-09"
    )
}

/// A terrain generated from a seed, as `eval --terrain-seed` makes it.
fn generated_terrain(seed: u64) -> Arc<Terrain> {
    Arc::new(Terrain::generate(
        format!("seed-{seed}"),
        seed,
        TerrainSpec::default(),
    ))
}

fn terrain_of(name: Option<&str>, seed: Option<u64>) -> Result<Arc<Terrain>> {
    match (name, seed) {
        (Some(name), None) => named_terrain(name),
        (None, Some(seed)) => Ok(generated_terrain(seed)),
        _ => bail!("give a terrain's name or a terrain seed, not both or neither"),
    }
}

fn sim_config(motor_noise: f64) -> Result<SimConfig> {
    let config = SimConfig {
        motor_noise,
        ..SimConfig::default()
    };
    config.validate()?;
    Ok(config)
}

fn rollout_config(steps: usize) -> Result<RolloutConfig> {
    gps_biped::rollout::check_steps(steps)?;
    Ok(RolloutConfig {
        steps,
        ..RolloutConfig::default()
    })
}

/// The return a trial's rewards sum to: the paper's unless a departure is asked for
/// (`gps_biped::task::RewardConfig`).
fn reward_config(
    failure_aware: bool,
    failure_cost: Option<f64>,
    clamped_torque: bool,
) -> Result<task::RewardConfig> {
    let paper = task::RewardConfig::default();
    let config = task::RewardConfig {
        failure_aware,
        failure_cost: failure_cost.unwrap_or(paper.failure_cost),
        torque: if clamped_torque {
            task::TorqueTerm::Clamped
        } else {
            task::TorqueTerm::Commanded
        },
        ..paper
    };
    config.validate()?;
    Ok(config)
}

fn action_of(values: &[f64]) -> Result<Action> {
    if values.len() != ACTION_DIM {
        bail!(
            "an action is {ACTION_DIM} joint torques, got {} values",
            values.len()
        );
    }
    if let Some(v) = values.iter().find(|v| !v.is_finite()) {
        bail!("an action's torques must be finite, got {v}");
    }
    Ok(std::array::from_fn(|k| values[k]))
}

fn failure_name(failure: task::Failure) -> String {
    serde_json::to_value(failure)
        .ok()
        .and_then(|v| v.as_str().map(str::to_string))
        .unwrap_or_else(|| format!("{failure:?}"))
}

/// One trial in progress: a fresh simulator on a terrain at the task's start state,
/// motor noise seeded with `noise_seed` (as the Rust `run_trial` starts one), stepped
/// from Python.
#[pyclass(module = "gps_biped._core")]
struct Trial {
    sim: Simulator,
    episode: Episode,
    steps: usize,
    reward: task::RewardConfig,
}

#[pymethods]
impl Trial {
    #[new]
    #[pyo3(signature = (terrain=None, *, terrain_seed=None, noise_seed=0, motor_noise=10.0, steps=700, failure_aware=false, failure_cost=None, clamped_torque=false))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        terrain: Option<&str>,
        terrain_seed: Option<u64>,
        noise_seed: u64,
        motor_noise: f64,
        steps: usize,
        failure_aware: bool,
        failure_cost: Option<f64>,
        clamped_torque: bool,
    ) -> PyResult<Self> {
        let start = || -> Result<Self> {
            let terrain = terrain_of(terrain, terrain_seed)?;
            let mut sim = Simulator::new(terrain.clone(), sim_config(motor_noise)?, noise_seed)?;
            sim.set_state(&task::initial_state(&terrain));
            let config = RolloutConfig {
                reward: reward_config(failure_aware, failure_cost, clamped_torque)?,
                ..rollout_config(steps)?
            };
            let episode = Episode::start(&sim, &config);
            Ok(Self {
                sim,
                episode,
                steps,
                reward: config.reward,
            })
        };
        start().map_err(value_error)
    }

    /// Under the failure-aware return, once the trial has failed: the fixed cost of every
    /// step it has left (what a trial that stops at its failure must add to keep the
    /// whole trial's return); else 0.
    fn absorbed_tail(&self) -> f64 {
        match self.episode.failure() {
            Some(_) if self.reward.failure_aware => {
                -self.reward.failure_cost * (self.steps - self.episode.steps()) as f64
            }
            _ => 0.0,
        }
    }

    /// The policy's features of the state the next action acts in.
    fn observation<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(py, self.episode.observation().features)
    }

    /// The biped's full state (positions, then velocities) before the next action.
    fn state<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(py, self.episode.observation().state)
    }

    /// Applies the torques for one control step (the physics with the GIL released)
    /// and returns the step's reward.
    fn step(&mut self, py: Python<'_>, action: PyReadonlyArray1<'_, f64>) -> PyResult<f64> {
        let action = action_of(action.as_slice()?).map_err(value_error)?;
        if self.episode.steps() >= self.steps {
            return Err(value_error(anyhow::anyhow!(
                "the trial has run its {} steps: start a new one",
                self.steps
            )));
        }
        let (sim, episode) = (&mut self.sim, &mut self.episode);
        py.detach(|| episode.step(sim, action)).map_err(value_error)
    }

    /// Control steps taken.
    #[getter]
    fn steps_taken(&self) -> usize {
        self.episode.steps()
    }

    /// The first failure so far, `(reason, step)`, or None.
    fn failure(&self) -> Option<(String, usize)> {
        self.episode
            .failure()
            .map(|(reason, step)| (failure_name(reason), step))
    }

    /// Horizontal distance the hip has travelled, m.
    fn distance(&self) -> f64 {
        self.episode.distance()
    }

    /// Whether the trial succeeds: every step taken, no failure.
    fn success(&self) -> bool {
        self.episode.failure().is_none() && self.episode.steps() == self.steps
    }

    /// The terrain's name.
    #[getter]
    fn terrain(&self) -> String {
        self.sim.terrain().name.clone()
    }

    /// The walker now, as `eval --render`'s animation draws it: `[300, 480, 3]` bytes.
    fn render<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray3<u8>>> {
        let traj = self.episode.trajectory();
        let rgb = gps_biped::render::frame_rgb(self.sim.terrain(), traj, traj.states.len() - 1)
            .map_err(value_error)?;
        let flat = PyArray1::from_vec(py, rgb.pixels);
        flat.reshape([rgb.height as usize, rgb.width as usize, 3])
    }
}

/// Plays recorded torques, one per step (the reference a Python-driven trial is
/// checked against).
struct Replay {
    actions: Vec<Action>,
}

impl Controller for Replay {
    fn act(&mut self, obs: &Observation) -> Action {
        self.actions[obs.step]
    }
}

/// The Rust rollout of `actions` (`[steps, 6]`) from the trial [`Trial`] would start
/// with the same arguments: `(features [steps, 30], rewards [steps], states
/// [steps + 1, 18], failure)`.
#[pyfunction]
#[pyo3(signature = (actions, terrain=None, *, terrain_seed=None, noise_seed=0, motor_noise=10.0))]
#[allow(clippy::type_complexity)]
fn rollout<'py>(
    py: Python<'py>,
    actions: PyReadonlyArray2<'py, f64>,
    terrain: Option<&str>,
    terrain_seed: Option<u64>,
    noise_seed: u64,
    motor_noise: f64,
) -> PyResult<(
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray1<f64>>,
    Bound<'py, PyArray2<f64>>,
    Option<(String, usize)>,
)> {
    let view = actions.as_array();
    let prepare = || -> Result<_> {
        let actions: Vec<Action> = view
            .rows()
            .into_iter()
            .map(|row| action_of(&row.to_vec()))
            .collect::<Result<_>>()?;
        let terrain = terrain_of(terrain, terrain_seed)?;
        let config = rollout_config(actions.len())?;
        Ok((actions, terrain, config, sim_config(motor_noise)?))
    };
    let (actions, terrain, config, sim) = prepare().map_err(value_error)?;
    let traj = py
        .detach(|| run_trial(&terrain, &sim, &mut Replay { actions }, &config, noise_seed))
        .map_err(value_error)?;
    let rows = |v: Vec<Vec<f64>>| PyArray2::from_vec2(py, &v);
    Ok((
        rows(traj.features.iter().map(|f| f.to_vec()).collect())?,
        PyArray1::from_slice(py, &traj.rewards),
        rows(traj.states.iter().map(|s| s.to_vec()).collect())?,
        traj.outcome
            .failure
            .map(|(reason, step)| (failure_name(reason), step)),
    ))
}

/// A trained policy from a Burn checkpoint (`best.bpk` with its `policy.json`), acting
/// on the environment's observations as it does in the Rust rollouts: the deterministic
/// mean torque, a recurrent net's state carried from call to call until `reset()`.
#[pyclass(module = "gps_biped._core")]
struct Policy {
    inference: Arc<InferencePolicy>,
    state: nalgebra::DVector<f64>,
}

#[pymethods]
impl Policy {
    #[new]
    fn new(path: std::path::PathBuf) -> PyResult<Self> {
        let load = || -> Result<RustPolicy> {
            let device = gps_biped::backend::Backend::DEFAULT.device()?;
            RustPolicy::load(&path, &device)
                .with_context(|| format!("cannot load the policy {}", path.display()))
        };
        let policy = load().map_err(value_error)?;
        let inference = Arc::new(InferencePolicy::new(&policy));
        Ok(Self {
            state: inference.initial_state(),
            inference,
        })
    }

    /// Clears a recurrent net's state (before every trial).
    fn reset(&mut self) {
        self.state = self.inference.initial_state();
    }

    /// The torques for one observation.
    fn __call__<'py>(
        &mut self,
        py: Python<'py>,
        observation: PyReadonlyArray1<'py, f64>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let features = observation.as_slice()?;
        if features.len() != FEATURE_DIM {
            return Err(value_error(anyhow::anyhow!(
                "an observation is {FEATURE_DIM} features, got {}",
                features.len()
            )));
        }
        let action = self.inference.mean(features, &mut self.state);
        Ok(PyArray1::from_slice(py, &action))
    }

    /// A fresh copy with its own recurrent state.
    fn fresh(&self) -> Self {
        Self {
            inference: self.inference.clone(),
            state: self.inference.initial_state(),
        }
    }

    /// Whether the net carries a state from step to step.
    #[getter]
    fn recurrent(&self) -> bool {
        !self.state.is_empty()
    }
}

/// A Python policy in the Rust rollout: the observation's features in, torques out,
/// called with the GIL held; `reset()` first when it has one. The first Python error
/// is kept in `error` (shared by every trial) and ends the calls: the trials then run
/// out with no torque, and the evaluation raises it.
struct PythonController {
    policy: Py<PyAny>,
    error: Arc<std::sync::Mutex<Option<PyErr>>>,
}

impl PythonController {
    fn call<T>(&self, f: impl FnOnce(Python<'_>, &Bound<'_, PyAny>) -> PyResult<T>) -> Option<T> {
        let mut error = self.error.lock().unwrap_or_else(|e| e.into_inner());
        if error.is_some() {
            return None;
        }
        Python::attach(|py| match f(py, self.policy.bind(py)) {
            Ok(value) => Some(value),
            Err(e) => {
                *error = Some(e);
                None
            }
        })
    }
}

impl Controller for PythonController {
    fn reset(&mut self) {
        self.call(|_, policy| {
            if policy.hasattr("reset")? {
                policy.call_method0("reset")?;
            }
            Ok(())
        });
    }

    fn act(&mut self, obs: &Observation) -> Action {
        self.call(|py, policy| {
            let features = PyArray1::from_slice(py, obs.features);
            let values: Vec<f64> = policy.call1((features,))?.extract()?;
            action_of(&values).map_err(value_error)
        })
        .unwrap_or(task::ZERO_ACTION)
    }
}

/// `eval`'s protocol for a Python policy: the fixed terrains of `set` (or the named
/// ones), `trials` noisy trials each with the motor-noise seeds `eval` uses for `seed`,
/// the success criterion, and `eval`'s JSON report (as a string). A policy with a
/// `reset` method carries a state: its trials run one at a time, each after `reset()`;
/// a stateless one (no `reset`) is called from the trials of every CPU at once.
#[pyfunction]
#[pyo3(signature = (policy, set="test", *, terrains=None, trials=5, seed=0, motor_noise=10.0, steps=700))]
#[allow(clippy::too_many_arguments)]
fn evaluate(
    py: Python<'_>,
    policy: Py<PyAny>,
    set: &str,
    terrains: Option<Vec<String>>,
    trials: usize,
    seed: u64,
    motor_noise: f64,
    steps: usize,
) -> PyResult<String> {
    let error = Arc::new(std::sync::Mutex::new(None));
    let run = || -> Result<String> {
        evaluation::check_trials(trials)?;
        let names: Vec<String> = match terrains {
            Some(names) if !names.is_empty() => names,
            Some(_) => bail!("no terrain to evaluate on"),
            None if set == "all" => bail!("evaluate on one set: train, val or test"),
            None => gps_biped::terrain::set_names(terrain_set(set)?),
        };
        let terrains: Vec<Arc<Terrain>> = names
            .iter()
            .map(|n| named_terrain(n))
            .collect::<Result<_>>()?;
        let sim = sim_config(motor_noise)?;
        let rollout = rollout_config(steps)?;
        let stateful = Python::attach(|py| policy.bind(py).hasattr("reset"))?;
        // Denormals flushed on the trials' threads, as `eval` runs them; the caller's
        // thread is left as it was.
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(if stateful { 1 } else { 0 })
            .start_handler(|_| {
                gps_biped::fpu::flush_denormals();
            })
            .build()?;
        let report = py.detach(|| {
            pool.install(|| {
                evaluation::evaluate(
                    &terrains,
                    |_| PythonController {
                        policy: Python::attach(|py| policy.clone_ref(py)),
                        error: error.clone(),
                    },
                    trials,
                    &sim,
                    &rollout,
                    seed,
                )
            })
        })?;
        let mut json = report.0.json(seed, motor_noise, steps, true);
        json.insert("set".into(), serde_json::json!(set));
        Ok(serde_json::Value::Object(json).to_string())
    };
    let result = run();
    // A Python error raised inside the policy wins over the report built around it.
    if let Some(err) = error.lock().unwrap_or_else(|e| e.into_inner()).take() {
        return Err(err);
    }
    result.map_err(value_error)
}

/// A set of fixed terrains by name.
fn terrain_set(name: &str) -> Result<gps_biped::terrain::TerrainSet> {
    use gps_biped::terrain::TerrainSet;
    Ok(match name {
        "train" => TerrainSet::Train,
        "val" => TerrainSet::Val,
        "test" => TerrainSet::Test,
        "all" => TerrainSet::All,
        other => bail!("unknown terrain set '{other}' (train, val, test or all)"),
    })
}

/// The fixed terrains' names, by set.
#[pyfunction]
fn terrain_names(set: &str) -> PyResult<Vec<String>> {
    Ok(gps_biped::terrain::set_names(
        terrain_set(set).map_err(value_error)?,
    ))
}

/// The 6 joints' torque limits, N·m, in the action's order.
#[pyfunction]
fn torque_limits() -> Vec<f64> {
    (0..ACTION_DIM)
        .map(gps_biped::biped::torque_limit)
        .collect()
}

/// The 30 features' names, in the observation's order.
#[pyfunction]
fn feature_names() -> Vec<&'static str> {
    task::FEATURE_NAMES.to_vec()
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Trial>()?;
    m.add_class::<Policy>()?;
    m.add_function(wrap_pyfunction!(rollout, m)?)?;
    m.add_function(wrap_pyfunction!(evaluate, m)?)?;
    m.add_function(wrap_pyfunction!(terrain_names, m)?)?;
    m.add_function(wrap_pyfunction!(torque_limits, m)?)?;
    m.add_function(wrap_pyfunction!(feature_names, m)?)?;
    m.add("FEATURE_DIM", FEATURE_DIM)?;
    m.add("ACTION_DIM", ACTION_DIM)?;
    m.add("CONTROL_DT", SimConfig::default().control_dt)?;
    Ok(())
}
