"""The RL baselines' runs stop cleanly on a signal. Needs the baselines' own setup
(torch, Stable-Baselines3: ``experiments/rl-baselines/setup.sh``); skipped without it,
as in CI."""

import json
import signal
import subprocess
import sys
import time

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


def wait_for_training(out, proc, seconds=120):
    """Until the run has written its first progress.json (training has begun), then a
    few seconds more."""
    deadline = time.monotonic() + seconds
    while not (out / "progress.json").exists():
        assert proc.poll() is None, proc.communicate()[0]
        assert time.monotonic() < deadline, "the run never began"
        time.sleep(0.2)
    time.sleep(3)


def test_sigterm_checkpoints_at_the_next_step_and_the_same_command_resumes(tmp_path):
    out = tmp_path / "run"
    proc = start(out)
    wait_for_training(out, proc)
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
    seen = []
    for line in proc.stdout:  # until the run says where it resumes (warnings may come first)
        seen.append(line)
        if line.startswith("resuming "):
            break
    assert seen and seen[-1] == f"resuming {out} at {steps} steps\n", seen
    time.sleep(3)
    proc.send_signal(signal.SIGINT)
    log = proc.communicate(timeout=120)[0]
    assert proc.returncode == 128 + signal.SIGINT, log
    assert json.loads((out / "progress.json").read_text())["steps"] > steps, log
