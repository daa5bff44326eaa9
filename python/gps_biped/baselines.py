"""Stable-Baselines3 PPO and sb3-contrib TQC on the biped's 10 training terrains, scored
by the paper's protocol (issue 29's baselines).

    python -m gps_biped.baselines train --algo ppo --seed 0 --budget 1260000 --out runs/rl/ppo-s0
    python -m gps_biped.baselines train --algo tqc --seed 0 --budget 1260000 --out runs/rl/tqc-s0

A run is resumable: it checkpoints the model (and TQC's replay buffer, and PPO's
observation normalization) every ``--checkpoint-every`` steps under ``--out``, and the
same command continues it; ``--budget`` may grow between sittings. SIGTERM or SIGINT (a
scheduler's time limit, Ctrl-C) checkpoints at the next step and exits with 128 + the
signal's number, so an ended sitting loses nothing. Every
``--eval-every`` steps the deterministic policy is scored on the validation terrains
(``curve.jsonl``: environment steps, validation success, wall and CPU seconds); at the
end, on the test terrains too (``result.json``). Settings are chosen on validation only.

The starting settings are the RL zoo's for BipedalWalkerHardcore-v3 (``rl-baselines3-zoo``
``hyperparams/ppo.yml`` and ``tqc.yml``); ``--set key=value`` overrides one.
Needs torch, stable-baselines3 and sb3-contrib: ``experiments/rl-baselines/setup.sh``.
"""

import argparse
import json
import os
import pathlib
import resource
import signal
import sys
import time

import numpy as np

import gps_biped

# The RL zoo's BipedalWalkerHardcore-v3 entries. "lin_X" is a rate decaying linearly
# from X to 0 over the run's budget.
#
# Two settings are the environment's:
# - unit_actions: the agent acts in [−1, 1] on every joint, scaled to the motors' torque
#   limits (±400 and ±200 N·m), as in BipedalWalker, which the zoo's settings are for.
#   In N·m, PPO's Gaussian starts with a standard deviation of 1, against 10 N·m of
#   motor noise and the hundreds a step needs: two PPO runs of 1.28 M steps so set
#   walked none of the validation trials, their validation return stuck at a fallen
#   walker's (experiments/rl-baselines/README.md).
# - terminate_on_failure=False: episodes run their 700 steps after a fall, the return
#   GPS maximizes too (its samples run on after a fall). The paper's reward is negative
#   at every step, so an episode that ends at its first fall scores higher the sooner
#   it falls.
# And the return: reward="paper" (the default) or "failure-aware", the environment's
# option (from the first failure every step costs a limp fall's 20.8), the one GPS's
# failure-aware recipe maximizes. Evaluation scores success either way.
SETTINGS = {
    "ppo": dict(
        unit_actions=True,
        terminate_on_failure=False,
        reward="paper",
        n_envs=16,
        normalize=True,
        n_steps=2048,
        batch_size=64,
        gae_lambda=0.95,
        gamma=0.99,
        n_epochs=10,
        ent_coef=0.001,
        learning_rate="lin_2.5e-4",
        clip_range="lin_0.2",
    ),
    "tqc": dict(
        unit_actions=True,
        terminate_on_failure=False,
        reward="paper",
        n_envs=1,
        normalize=False,
        learning_rate="lin_7.3e-4",
        buffer_size=1_000_000,
        batch_size=256,
        ent_coef="auto",
        gamma=0.99,
        tau=0.01,
        train_freq=1,
        gradient_steps=1,
        learning_starts=10_000,
        policy_kwargs="dict(net_arch=[400, 300])",
    ),
}


def _parse_value(text):
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def settings_for(algo, overrides):
    settings = dict(SETTINGS[algo])
    for item in overrides:
        key, sep, value = item.partition("=")
        if not sep or key not in settings:
            raise SystemExit(f"--set {item}: not key=value with a key of {sorted(settings)}")
        settings[key] = _parse_value(value)
    return settings


def _schedule(value):
    """"lin_X": X times SB3's remaining progress, which runs from 1 to 0 over the budget
    (a resumed run learns up to the same total, so the decay continues where it was)."""
    if isinstance(value, str) and value.startswith("lin_"):
        start = float(value[4:])
        return lambda progress: start * progress
    return value


def make_env(settings, seed):
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    from gps_biped.env import GpsBipedEnv

    wrapper = None
    if settings["unit_actions"]:
        from gymnasium.wrappers import RescaleAction

        def wrapper(env):
            return RescaleAction(env, min_action=-1.0, max_action=1.0)

    venv = make_vec_env(
        GpsBipedEnv,
        n_envs=settings["n_envs"],
        seed=seed,
        env_kwargs=dict(terrains="train", terrain_order="sample",
                        terminate_on_failure=settings["terminate_on_failure"],
                        reward=settings.get("reward", "paper")),
        wrapper_class=wrapper,
    )
    if settings["normalize"]:
        venv = VecNormalize(venv, gamma=settings.get("gamma", 0.99))
    return venv


def policy_kwargs(settings):
    """The run's `policy_kwargs` as SB3 takes them (a setting holds them as text)."""
    value = settings.get("policy_kwargs", {})
    return eval(value, {"dict": dict}) if isinstance(value, str) else value  # noqa: S307


def build(algo, settings, venv, seed):
    env_keys = ("n_envs", "normalize", "terminate_on_failure", "unit_actions", "reward")
    kwargs = {k: v for k, v in settings.items() if k not in env_keys}
    for key in ("learning_rate", "clip_range"):
        if key in kwargs:
            kwargs[key] = _schedule(kwargs[key])
    if "policy_kwargs" in kwargs:
        kwargs["policy_kwargs"] = policy_kwargs(settings)
    if algo == "ppo":
        from stable_baselines3 import PPO

        return PPO("MlpPolicy", venv, seed=seed, device="cpu", verbose=0, **kwargs)
    from sb3_contrib import TQC

    return TQC("MlpPolicy", venv, seed=seed, device="cpu", verbose=0, **kwargs)


def load(algo, path, venv):
    if algo == "ppo":
        from stable_baselines3 import PPO

        return PPO.load(path, env=venv, device="cpu")
    from sb3_contrib import TQC

    return TQC.load(path, env=venv, device="cpu")


def deterministic_policy(model, venv, unit_actions):
    """Observation → torques, through the run's observation normalization (the
    ``VecNormalize`` in ``venv``, of any vector env) and, with unit actions, their
    scaling to the torque limits: ``gps_biped.sb3_policy``, which refuses a
    ``unit_actions`` that contradicts the model's action space."""
    from stable_baselines3.common.vec_env import unwrap_vec_normalize

    import gps_biped

    return gps_biped.sb3_policy(model, unit_actions=unit_actions,
                                normalize=unwrap_vec_normalize(venv))


def _cpu_seconds():
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _peak_memory_bytes():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


class Run:
    """The run directory: checkpoint, progress, curve, result."""

    def __init__(self, out):
        self.out = pathlib.Path(out)
        self.out.mkdir(parents=True, exist_ok=True)
        self.progress_path = self.out / "progress.json"

    def progress(self):
        if self.progress_path.exists():
            return json.loads(self.progress_path.read_text())
        return None

    def write_json(self, name, value):
        tmp = self.out / f".{name}.tmp"
        tmp.write_text(json.dumps(value, indent=2) + "\n")
        os.replace(tmp, self.out / name)

    def append_curve(self, row):
        with open(self.out / "curve.jsonl", "a") as f:
            f.write(json.dumps(row) + "\n")


def train(args):
    import torch

    torch.set_num_threads(args.threads)
    settings = settings_for(args.algo, args.set)
    run = Run(args.out)
    progress = run.progress()
    venv = make_env(settings, args.seed)
    if progress is not None:
        # Runs recorded before the return was a setting ran the paper's.
        recorded = {"reward": "paper", **progress["settings"]}
        if progress["algo"] != args.algo or progress["seed"] != args.seed or recorded != settings:
            raise SystemExit(
                f"{run.out} holds a {progress['algo']} run with seed {progress['seed']} and other "
                "settings: give another --out"
            )
        if settings["normalize"]:
            from stable_baselines3.common.vec_env import VecNormalize

            venv = VecNormalize.load(str(run.out / "vecnormalize.pkl"), venv.venv)
        model = load(args.algo, str(run.out / "model.zip"), venv)
        if args.algo == "tqc" and (run.out / "replay_buffer.pkl").exists():
            model.load_replay_buffer(str(run.out / "replay_buffer.pkl"))
        done, wall, cpu = progress["steps"], progress["wall_seconds"], progress["cpu_seconds"]
        print(f"resuming {run.out} at {done} steps", flush=True)
    else:
        model = build(args.algo, settings, venv, args.seed)
        done, wall, cpu = 0, 0.0, 0.0
        run.write_json(
            "progress.json",
            dict(algo=args.algo, seed=args.seed, settings=settings, steps=0, wall_seconds=0.0, cpu_seconds=0.0),
        )
    start_wall, start_cpu = time.perf_counter(), _cpu_seconds()
    from stable_baselines3.common.callbacks import BaseCallback

    # A signal only asks: the step in progress finishes, then the run checkpoints.
    asked = []
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda signum, _frame: asked.append(signum))

    def elapsed():
        return wall + time.perf_counter() - start_wall, cpu + _cpu_seconds() - start_cpu

    def checkpoint(steps):
        # Each file is written beside its name and renamed over it, so a kill at any
        # instant leaves the last checkpoint whole (progress.json is renamed last).
        tmp = run.out / ".model.tmp.zip"
        model.save(str(tmp))
        os.replace(tmp, run.out / "model.zip")
        if args.algo == "tqc":
            tmp = run.out / ".replay_buffer.tmp.pkl"
            model.save_replay_buffer(str(tmp))
            os.replace(tmp, run.out / "replay_buffer.pkl")
        if settings["normalize"]:
            tmp = run.out / ".vecnormalize.tmp.pkl"
            venv.save(str(tmp))
            os.replace(tmp, run.out / "vecnormalize.pkl")
        w, c = elapsed()
        run.write_json(
            "progress.json",
            dict(algo=args.algo, seed=args.seed, settings=settings, steps=steps, wall_seconds=w, cpu_seconds=c),
        )

    def score(set_name):
        training = getattr(venv, "training", None)
        if training is not None:
            venv.training = False
        report = gps_biped.evaluate(deterministic_policy(model, venv, settings["unit_actions"]), set=set_name)
        if training is not None:
            venv.training = training
        return report

    def validate(steps):
        val = score("val")
        w, c = elapsed()
        row = dict(steps=steps, val_success=val["success_rate"], val_mean_return=val["mean_return"],
                   wall_seconds=w, cpu_seconds=c)
        run.append_curve(row)
        print(json.dumps(row), flush=True)

    class Sittings(BaseCallback):
        """Checkpoints every --checkpoint-every steps and scores the validation terrains
        every --eval-every, inside one learn() up to the budget (a kill loses at most
        the steps since the last checkpoint)."""

        def __init__(self):
            super().__init__()
            self.next_checkpoint = (done // args.checkpoint_every + 1) * args.checkpoint_every
            self.next_eval = (done // args.eval_every + 1) * args.eval_every
            self.announced = False

        def _on_step(self):
            steps = self.model.num_timesteps
            if not self.announced:
                # The first step of this sitting is taken: a signal from now on stops
                # the run past where it began (what the tests wait for).
                print(f"training at {steps} steps", flush=True)
                self.announced = True
            if asked:
                checkpoint(steps)
                return False
            if steps >= self.next_eval:
                validate(steps)
                self.next_eval += args.eval_every
            if steps >= self.next_checkpoint:
                checkpoint(steps)
                self.next_checkpoint += args.checkpoint_every
            return True

    if done < args.budget:
        model.learn(total_timesteps=args.budget - done, reset_num_timesteps=False,
                    callback=Sittings(), progress_bar=False)
        done = model.num_timesteps
        if asked:
            print(f"stopped by signal {asked[0]} at {done} steps, checkpointed: the same command "
                  "resumes it", flush=True)
            raise SystemExit(128 + asked[0])
        checkpoint(done)
        validate(done)
    test = score("test")
    val = score("val")
    result = dict(
        algo=args.algo,
        seed=args.seed,
        settings=settings,
        budget=args.budget,
        steps=int(model.num_timesteps),
        val_success=val["success_rate"],
        test_success=test["success_rate"],
        test_report=test,
        wall_seconds=elapsed()[0],
        cpu_seconds=elapsed()[1],
        peak_memory_bytes=_peak_memory_bytes(),
    )
    run.write_json("result.json", result)
    print(json.dumps({k: v for k, v in result.items() if k != "test_report"}), flush=True)


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m gps_biped.baselines", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    t = sub.add_parser("train", help="train (or resume) one PPO or TQC run")
    t.add_argument("--algo", choices=sorted(SETTINGS), required=True)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--budget", type=int, required=True, help="environment steps in all")
    t.add_argument("--out", required=True, help="the run directory")
    t.add_argument("--eval-every", type=int, default=100_000)
    t.add_argument("--checkpoint-every", type=int, default=50_000)
    t.add_argument("--threads", type=int, default=1, help="torch threads")
    t.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = parser.parse_args(argv)
    if args.budget <= 0 or args.eval_every <= 0 or args.checkpoint_every <= 0:
        parser.error("--budget, --eval-every and --checkpoint-every must be positive")
    train(args)


if __name__ == "__main__":
    sys.exit(main())
