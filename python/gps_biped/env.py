"""The biped as a Gymnasium environment: ``gymnasium.make("GpsBiped-v0", ...)``.

Each step runs the project's own rollout step in Rust (the trajectory equals the Rust
rollout's under the same seed, step for step); the physics runs with the GIL released.

- **Observation**: the 30 task features the networks take (``gps_biped._core.feature_names()``),
  float64, unnormalized. The paper's configs hide feature 29 from their nets.
- **Action**: the 6 joint torques in N·m, bounded by the motors' limits (400, 400, 200
  per leg); motor noise (``motor_noise`` N·m, Gaussian) is added by the simulator.
- **Reward**: the paper's, per step (``src/task.rs``, ``gps_biped::task``), unless
  ``reward="failure-aware"``: from the first failure every remaining step costs
  ``failure_cost`` (default a limp fall's, 20.8), whatever the policy does; an episode
  that terminates at its failure gets the remaining steps' cost in its last reward, so
  its return is the whole trial's. ``clamped_torque=True`` penalizes the torques as the
  motors apply them (clamped to their limits). Both are the Rust configs' ``[reward]``
  keys.
- **Termination**: ``terminated`` at the first failure of the project's success
  criterion (a body part on the ground, trunk tilt, hip too low, no progress), unless
  ``terminate_on_failure=False``; ``truncated`` after ``max_steps`` (700) steps.
- **info**: ``terrain``, ``noise_seed`` (at reset), ``failure`` and ``failure_step``,
  ``distance`` (m the hip travelled), ``success`` (all steps without a failure).
- **Terrains**: ``terrain="train-03"`` (a fixed terrain or a terrain file), a list
  ``terrains=[...]`` taken in turn (``terrain_order="cycle"``) or drawn per episode
  (``"sample"``); ``terrains="train"`` is the 10 training terrains; or
  ``terrain_seed=…`` for a generated one. ``reset(options={"terrain": name})`` picks
  one for a single episode.
- ``reset(seed=…)`` restarts the episode stream: the same terrains and motor noise.
"""

import gymnasium
import numpy as np
from gymnasium import spaces

from . import _core

_SETS = ("train", "val", "test")


class GpsBipedEnv(gymnasium.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": int(round(1.0 / _core.CONTROL_DT))}

    def __init__(
        self,
        terrain=None,
        *,
        terrains=None,
        terrain_order="cycle",
        terrain_seed=None,
        motor_noise=10.0,
        max_steps=700,
        terminate_on_failure=True,
        render_mode=None,
        reward="paper",
        failure_cost=None,
        clamped_torque=False,
    ):
        if reward not in ("paper", "failure-aware"):
            raise ValueError(f"reward must be 'paper' or 'failure-aware', got {reward!r}")
        if failure_cost is not None and reward != "failure-aware":
            raise ValueError("failure_cost is the failure-aware return's: give reward='failure-aware'")
        self.reward_options = {
            "failure_aware": reward == "failure-aware",
            "failure_cost": None if failure_cost is None else float(failure_cost),
            "clamped_torque": bool(clamped_torque),
        }
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if terrain_order not in ("cycle", "sample"):
            raise ValueError(f"terrain_order must be 'cycle' or 'sample', got {terrain_order!r}")
        if terrain_seed is not None and (
            isinstance(terrain_seed, bool) or not isinstance(terrain_seed, (int, np.integer))
            or terrain_seed < 0
        ):
            raise ValueError(f"terrain_seed must be an integer ≥ 0, got {terrain_seed!r}")
        given = sum(x is not None for x in (terrain, terrains, terrain_seed))
        if given > 1:
            raise ValueError("give one of terrain, terrains and terrain_seed")
        if isinstance(terrains, str):
            if terrains not in _SETS:
                raise ValueError(f"terrains='{terrains}': a set is one of {_SETS}")
            terrains = _core.terrain_names(terrains)
        if terrains is not None:
            terrains = list(terrains)
            if not terrains:
                raise ValueError("terrains is empty")
        elif terrain_seed is None:
            terrains = [terrain if terrain is not None else "train-00"]
        self.terrains = terrains
        self.terrain_seed = terrain_seed
        self.terrain_order = terrain_order
        self.motor_noise = float(motor_noise)
        self.max_steps = int(max_steps)
        self.terminate_on_failure = bool(terminate_on_failure)
        self.render_mode = render_mode
        # Fail here, not at the first reset, on a bad terrain, noise or length.
        for name in terrains or [None]:
            self._trial_on(name, 0)
        limits = np.asarray(_core.torque_limits(), dtype=np.float64)
        self.action_space = spaces.Box(-limits, limits, dtype=np.float64)
        self.observation_space = spaces.Box(
            -np.inf, np.inf, shape=(_core.FEATURE_DIM,), dtype=np.float64
        )
        self._episode = 0
        self._trial = None

    def _trial_on(self, name, noise_seed):
        if name is None:
            return _core.Trial(
                terrain_seed=self.terrain_seed,
                noise_seed=noise_seed,
                motor_noise=self.motor_noise,
                steps=self.max_steps,
                **self.reward_options,
            )
        return _core.Trial(
            name,
            noise_seed=noise_seed,
            motor_noise=self.motor_noise,
            steps=self.max_steps,
            **self.reward_options,
        )

    def _next_terrain(self, options):
        if options and "terrain" in options:
            return options["terrain"]
        if self.terrains is None:
            return None
        if self.terrain_order == "sample":
            return self.terrains[int(self.np_random.integers(len(self.terrains)))]
        return self.terrains[self._episode % len(self.terrains)]

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if seed is not None:
            self._episode = 0
        name = self._next_terrain(options)
        noise_seed = int(self.np_random.integers(0, 2**63 - 1))
        self._trial = self._trial_on(name, noise_seed)
        self._episode += 1
        info = {"terrain": self._trial.terrain, "noise_seed": noise_seed}
        return self._trial.observation(), info

    def step(self, action):
        if self._trial is None:
            raise RuntimeError("call reset() before step()")
        action = np.asarray(action, dtype=np.float64).reshape(-1)
        reward = self._trial.step(action)
        failure = self._trial.failure()
        terminated = failure is not None and self.terminate_on_failure
        if terminated:
            reward += self._trial.absorbed_tail()
        truncated = not terminated and self._trial.steps_taken >= self.max_steps
        info = {
            "terrain": self._trial.terrain,
            "distance": self._trial.distance(),
            "failure": failure[0] if failure else None,
            "failure_step": failure[1] if failure else None,
            "success": self._trial.success(),
        }
        return self._trial.observation(), float(reward), terminated, truncated, info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if self._trial is None:
            raise RuntimeError("call reset() before render()")
        return self._trial.render()
