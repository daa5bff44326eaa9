"""The RL baselines' runs stop cleanly on a signal. Needs the baselines' own setup
(torch, Stable-Baselines3: ``experiments/rl-baselines/setup.sh``); skipped without it,
as in CI."""

import json
import signal
import subprocess
import sys

import pytest

pytest.importorskip("stable_baselines3")

# A small PPO: two environments, 64-step rollouts, no validation or checkpoint due.
ARGS = [
    "--algo", "ppo", "--seed", "0", "--budget", "1000000",
    "--eval-every", "1000000", "--checkpoint-every", "1000000",
    "--set", "n_envs=2", "--set", "n_steps=64", "--set", "batch_size=64", "--set", "n_epochs=1",
]


def start(out):
    cmd = [sys.executable, "-m", "gps_biped.baselines", "train", "--out", str(out), *ARGS]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def wait_for_training(proc):
    """Reads the run's output until it says its first step of this sitting is taken
    (warnings may come first), and returns what it read."""
    seen = []
    for line in proc.stdout:
        seen.append(line)
        if line.startswith("training at "):
            return seen
    raise AssertionError(f"the run ended before training: {''.join(seen)}{proc.wait()}")


def test_sigterm_checkpoints_at_the_next_step_and_the_same_command_resumes(tmp_path):
    out = tmp_path / "run"
    proc = start(out)
    wait_for_training(proc)
    proc.send_signal(signal.SIGTERM)
    log = proc.communicate(timeout=120)[0]
    assert proc.returncode == 128 + signal.SIGTERM, log
    steps = json.loads((out / "progress.json").read_text())["steps"]
    # Nothing was due before the budget's end: the signal alone made this checkpoint.
    assert 0 < steps < 1_000_000, log
    assert f"stopped by signal {int(signal.SIGTERM)} at {steps} steps" in log, log
    assert (out / "model.zip").exists() and (out / "vecnormalize.pkl").exists()
    # The same command resumes it there; Ctrl-C stops it the same way.
    proc = start(out)
    seen = wait_for_training(proc)
    assert f"resuming {out} at {steps} steps\n" in seen, seen
    assert seen[-1].startswith("training at "), seen
    proc.send_signal(signal.SIGINT)
    log = proc.communicate(timeout=120)[0]
    assert proc.returncode == 128 + signal.SIGINT, log
    assert json.loads((out / "progress.json").read_text())["steps"] > steps, log
