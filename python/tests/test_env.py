"""The Gymnasium environment and the evaluation protocol against the Rust side."""

import json
import pathlib
import subprocess

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import gps_biped
from gps_biped import _core

ROOT = pathlib.Path(__file__).resolve().parents[2]
MODEL = ROOT / "models" / "reference" / "deep50" / "best.bpk"


def test_the_environment_passes_gymnasiums_checker():
    env = gymnasium.make("GpsBiped-v0", terrain="train-01", render_mode="rgb_array")
    check_env(env.unwrapped, skip_render_check=False)


def drive(env, policy, seed):
    obs, info = env.reset(seed=seed)
    observations, actions, rewards = [obs], [], []
    while True:
        action = policy(obs)
        obs, reward, terminated, truncated, info = env.step(action)
        observations.append(obs)
        actions.append(action)
        rewards.append(reward)
        if terminated or truncated:
            return np.array(observations), np.array(actions), np.array(rewards), info


def test_a_trajectory_driven_from_python_is_the_rust_rollout_step_for_step():
    # The committed deep 50 walks its 700 steps; its torques, replayed by the Rust
    # rollout with the episode's motor-noise seed, give the same features, rewards and
    # outcome to the last bit.
    env = gymnasium.make("GpsBiped-v0", terrain="test-03")
    policy = gps_biped.Policy(str(MODEL))
    obs, info = env.reset(seed=11)
    noise_seed = info["noise_seed"]
    observations, actions, rewards, last = drive(env, policy, seed=11)
    assert len(actions) == 700 and last["success"], last
    features, rust_rewards, states, failure = _core.rollout(
        actions, "test-03", noise_seed=noise_seed
    )
    assert failure is None
    np.testing.assert_array_equal(observations[:-1], features)
    np.testing.assert_array_equal(rewards, rust_rewards)
    assert states.shape == (701, 18)
    assert last["distance"] == pytest.approx(states[-1, 0] - states[0, 0], abs=0.0)


def test_failure_terminates_and_the_rust_rollout_fails_at_the_same_step():
    env = gymnasium.make("GpsBiped-v0", terrain="train-00")
    limp = lambda obs: np.zeros(6)
    obs, info = env.reset(seed=3)
    observations, actions, rewards, last = drive(env, limp, seed=3)
    assert last["failure"] is not None and not last["success"]
    assert len(actions) == last["failure_step"] < 700
    features, rust_rewards, _, failure = _core.rollout(
        np.zeros((700, 6)), "train-00", noise_seed=info["noise_seed"]
    )
    assert failure == (last["failure"], last["failure_step"])
    np.testing.assert_array_equal(rewards, rust_rewards[: len(rewards)])
    # Without termination the episode runs its 700 steps and stays failed.
    env = gymnasium.make("GpsBiped-v0", terrain="train-00", terminate_on_failure=False)
    _, actions, _, last = drive(env, limp, seed=3)
    assert len(actions) == 700 and last["failure"] == failure[0] and not last["success"]


def test_the_failure_aware_reward_is_the_papers_until_the_failure_then_its_cost():
    # The limp walker under both returns, by hand: the paper's reward before the
    # failure; terminated, the last reward carries the cost of every step left; run on,
    # every step after the failure costs exactly failure_cost.
    limp = lambda obs: np.zeros(6)
    paper = gymnasium.make("GpsBiped-v0", terrain="train-00", terminate_on_failure=False)
    _, _, paper_rewards, _ = drive(paper, limp, seed=3)
    aware = gymnasium.make(
        "GpsBiped-v0", terrain="train-00", reward="failure-aware", failure_cost=17.5
    )
    _, actions, rewards, last = drive(aware, limp, seed=3)
    f = last["failure_step"]
    assert len(actions) == f < 700
    np.testing.assert_array_equal(rewards[:-1], paper_rewards[: f - 1])
    assert rewards[-1] == pytest.approx(paper_rewards[f - 1] - 17.5 * (700 - f), abs=1e-9)
    untermin = gymnasium.make(
        "GpsBiped-v0",
        terrain="train-00",
        reward="failure-aware",
        failure_cost=17.5,
        terminate_on_failure=False,
    )
    _, _, full, _ = drive(untermin, limp, seed=3)
    assert len(full) == 700 and np.all(full[f:] == -17.5)
    assert full.sum() == pytest.approx(rewards.sum(), rel=1e-12)
    with pytest.raises(ValueError, match="reward"):
        gymnasium.make("GpsBiped-v0", reward="aware")
    with pytest.raises(ValueError, match="failure_cost"):
        gymnasium.make("GpsBiped-v0", failure_cost=3.0)


def test_reset_with_a_seed_repeats_the_terrains_and_the_noise():
    env = gymnasium.make("GpsBiped-v0", terrains="train", terrain_order="sample")
    runs = []
    for _ in range(2):
        obs, info = env.reset(seed=7)
        names = [info["terrain"]] + [env.reset()[1]["terrain"] for _ in range(4)]
        seeds = info["noise_seed"]
        runs.append((names, seeds))
    assert runs[0] == runs[1]
    cycle = gymnasium.make("GpsBiped-v0", terrains=["val-00", "val-01"])
    cycle.reset(seed=1)
    assert [cycle.reset()[1]["terrain"] for _ in range(3)] == ["val-01", "val-00", "val-01"]
    generated = gymnasium.make("GpsBiped-v0", terrain_seed=42)
    assert generated.reset(seed=0)[1]["terrain"] == "seed-42"


def test_bad_input_is_refused_with_a_clear_error():
    with pytest.raises(ValueError, match="unknown terrain"):
        gymnasium.make("GpsBiped-v0", terrain="nowhere-00")
    with pytest.raises(ValueError, match="one of terrain"):
        gymnasium.make("GpsBiped-v0", terrain="train-00", terrain_seed=3)
    with pytest.raises(ValueError, match="between 1 and"):
        gymnasium.make("GpsBiped-v0", max_steps=0)
    env = gymnasium.make("GpsBiped-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="6 joint torques"):
        env.step(np.zeros(5))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.full(6, np.nan))


def test_rgb_array_draws_the_walker():
    env = gymnasium.make("GpsBiped-v0", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (300, 480, 3) and frame.dtype == np.uint8
    assert frame.min() < 100 < frame.max()


def eval_binary_report(set_name):
    binary = ROOT / "target" / "release" / "eval"
    assert binary.exists(), f"{binary} is missing: run `cargo build --release --bin eval`"
    out = subprocess.run(
        [str(binary), "--model", str(MODEL), "--set", set_name],
        cwd=ROOT,
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    return json.loads(out.strip().splitlines()[-1])


def test_evaluate_scores_exactly_the_trials_eval_scores():
    # The committed deep 50 through Python, called for every torque, both as a
    # stateless callable (trials on both cores) and as a policy with reset() (one
    # trial at a time): eval's report, number for number.
    expected = eval_binary_report("val")
    policy = gps_biped.Policy(str(MODEL))
    stateless = lambda obs, p=policy.fresh(): p(obs)
    for candidate in (stateless, policy):
        report = gps_biped.evaluate(candidate, set="val")
        for key in ("success_rate", "trials", "per_terrain", "mean_return", "mean_speed",
                    "mean_head_height", "seed", "motor_noise", "steps"):
            assert report[key] == expected[key], key


def test_a_policy_that_raises_fails_the_evaluation():
    def broken(obs):
        raise RuntimeError("no torques today")

    with pytest.raises(RuntimeError, match="no torques today"):
        gps_biped.evaluate(broken, terrains=["train-00"], trials=1, steps=5)


def test_every_python_error_names_its_parameter_or_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing.bpk"):
        gps_biped.Policy(str(tmp_path / "missing.bpk"))
    from gps_biped.policy import load

    with pytest.raises(ValueError, match=r"best\.bpk is not a SafeTensors file"):
        load(str(MODEL))
    policy = lambda obs: np.zeros(6)
    for name, value in (("trials", -1), ("trials", 0), ("seed", -3), ("steps", 0)):
        with pytest.raises(ValueError, match=f"{name} must be at least"):
            gps_biped.evaluate(policy, terrains=["train-00"], **{name: value})
    with pytest.raises(TypeError, match="trials must be an integer"):
        gps_biped.evaluate(policy, terrains=["train-00"], trials=1.5)
    with pytest.raises(ValueError, match="terrain_seed must be an integer"):
        gymnasium.make("GpsBiped-v0", terrain_seed=-1)
    with pytest.raises(ValueError, match=r"shape \(6,\) or \(1, 6\); got an array of shape \(6, 1\)"):
        gps_biped.evaluate(lambda obs: np.zeros((6, 1)), terrains=["train-00"], trials=1, steps=5)


def test_policies_may_return_a_batch_of_one_a_list_or_a_tensor_like_array():
    # The same torques in four forms score the same trials to the last digit.
    limits = np.asarray(_core.torque_limits())
    u = 0.05 * limits

    class TensorLike:  # what a torch tensor offers: detach().cpu().numpy()
        def __init__(self, a):
            self.a = a

        def detach(self):
            return self

        def cpu(self):
            return self

        def numpy(self):
            return self.a

    forms = [lambda obs: u, lambda obs: u[None, :], lambda obs: list(u),
             lambda obs: TensorLike(u)]
    reports = [gps_biped.evaluate(f, terrains=["train-00"], trials=2, steps=50) for f in forms]
    for report in reports[1:]:
        assert report["mean_return"] == reports[0]["mean_return"]
        assert report["per_terrain"] == reports[0]["per_terrain"]


def test_a_checkpoint_takes_lists_and_float32_as_the_float64_features():
    policy = gps_biped.Policy(str(MODEL))
    obs, _ = gymnasium.make("GpsBiped-v0", terrain="train-00").reset(seed=0)
    expected = policy.fresh()(obs)
    np.testing.assert_array_equal(policy.fresh()(list(obs)), expected)
    x32 = obs.astype(np.float32)
    np.testing.assert_array_equal(policy.fresh()(x32), policy.fresh()(x32.astype(np.float64)))
    with pytest.raises(ValueError, match="30 features"):
        policy(np.zeros(29))


class FakeModel:
    """Stable-Baselines3's interface: predict and action_space, and a VecNormalize."""

    def __init__(self, space, action, normalizer=None):
        self.action_space = space
        self.action = np.asarray(action)
        self.normalizer = normalizer
        self.seen = []

    def predict(self, obs, deterministic=False):
        assert deterministic
        self.seen.append(np.array(obs))
        return self.action, None

    def get_vec_normalize_env(self):
        return self.normalizer


def test_an_sb3_model_in_unit_actions_is_scaled_to_the_torque_limits_and_a_wrong_space_refused():
    from gymnasium import spaces

    limits = np.asarray(_core.torque_limits())
    unit = FakeModel(spaces.Box(-1.0, 1.0, shape=(6,), dtype=np.float32), np.full(6, 0.05))
    newton = FakeModel(spaces.Box(-limits, limits, dtype=np.float64), 0.05 * limits)
    direct = gps_biped.evaluate(lambda obs: 0.05 * limits, terrains=["train-00"], trials=2, steps=50)
    for model in (unit, newton):
        report = gps_biped.evaluate(model, terrains=["train-00"], trials=2, steps=50)
        assert report["mean_return"] == direct["mean_return"]
    with pytest.raises(ValueError, match="neither the torques in N·m"):
        gps_biped.evaluate(FakeModel(spaces.Box(-5.0, 5.0, shape=(6,)), np.zeros(6)),
                           terrains=["train-00"], trials=1, steps=5)
    with pytest.raises(ValueError, match=r"unit_actions=False.*\[-1, 1\]"):
        gps_biped.sb3_policy(unit, unit_actions=False)

    class Normalizer:
        def normalize_obs(self, obs):
            return obs * 0.0 + 7.0

    normalized = FakeModel(spaces.Box(-1.0, 1.0, shape=(6,)), np.zeros(6), Normalizer())
    gps_biped.evaluate(normalized, terrains=["train-00"], trials=1, steps=3)
    assert normalized.seen and all((x == 7.0).all() for x in normalized.seen)
