"""gps-biped from Python.

- ``gymnasium.make("GpsBiped-v0", terrain=..., motor_noise=10.0, ...)``: the biped on
  the project's terrains as a Gymnasium environment (``gps_biped.env``), on the Rust
  simulator and rollout.
- ``gps_biped.evaluate(policy, set="test")``: the paper's evaluation protocol, exactly
  as ``eval`` runs it, for any Python policy (features in, torques out).
- ``gps_biped.Policy("models/…/best.bpk")``: a trained network from its Burn
  checkpoint, acting as it does in the Rust rollouts.
- ``gps_biped.sb3_policy(model)``: a Stable-Baselines3 model as a policy in N·m, through
  its observation normalization and action scaling (``evaluate`` applies it itself).
- ``gps_biped.policy``: policies exported by ``export`` (SafeTensors), in numpy or
  PyTorch; needs only numpy, not the compiled extension.

Install with ``pip install ./python`` from the repository (it builds the extension with
maturin); ``python/README.md`` is the guide.
"""

import json
import os

import numpy as np

try:
    from . import _core
except ImportError:  # the source tree without the extension: gps_biped.policy alone
    _core = None

ENV_ID = "GpsBiped-v0"
FEATURE_DIM = 30
ACTION_DIM = 6


def torque_limits():
    """The 6 joints' torque limits, N·m, in the action's order."""
    return _need_core().torque_limits()


def _need_core():
    if _core is None:
        raise ImportError(
            "gps_biped's extension is not built: run `pip install ./python` in the repository"
        )
    return _core


def register_envs():
    """Registers ``GpsBiped-v0`` with Gymnasium (done on import)."""
    import gymnasium

    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point="gps_biped.env:GpsBipedEnv")


def _check_count(name, value, minimum):
    """An integer parameter, named in the error when it is not one or is too small."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} must be an integer, got {value!r}")
    if value < minimum:
        raise ValueError(f"{name} must be at least {minimum}, got {value}")
    return int(value)


def _observation(observation):
    """The 30 features as a float64 vector, from anything numpy reads (a list, float32)."""
    x = np.asarray(observation, dtype=np.float64)
    if x.shape != (FEATURE_DIM,):
        raise ValueError(f"an observation is {FEATURE_DIM} features, got an array of shape {x.shape}")
    return np.ascontiguousarray(x)


def _torques(value):
    """A policy's output as the 6 torques: a numpy array or list of 6, a batch of one
    ((1, 6), as Stable-Baselines3 and torch modules return), or a torch tensor."""
    if hasattr(value, "detach"):  # a torch tensor, on any device
        value = value.detach().cpu().numpy()
    u = np.asarray(value, dtype=np.float64)
    if u.shape == (1, ACTION_DIM):
        u = u[0]
    if u.shape != (ACTION_DIM,):
        raise ValueError(
            f"a policy returns the {ACTION_DIM} torques in N·m, shape ({ACTION_DIM},) or "
            f"(1, {ACTION_DIM}); got an array of shape {u.shape}"
        )
    return u


def _box_is(space, low, high):
    return (
        hasattr(space, "low")
        and np.shape(space.low) == (ACTION_DIM,)
        and np.allclose(space.low, low)
        and np.allclose(space.high, high)
    )


def sb3_policy(model, unit_actions=None, normalize=None):
    """A Stable-Baselines3 model as observation → torques: its deterministic ``predict``,
    through the observation normalization it was trained behind (its ``VecNormalize``,
    as ``model.get_vec_normalize_env()`` holds it, or ``normalize``) and, for a model
    trained behind ``RescaleAction(-1, 1)``, the scaling of its actions to the torque
    limits. ``unit_actions`` is read from the model's action space; a value that
    contradicts it, or an action space that is neither the torques in N·m nor [−1, 1],
    is refused."""
    limits = np.asarray(torque_limits(), dtype=np.float64)
    space = getattr(model, "action_space", None)
    if _box_is(space, -limits, limits):
        units = False
    elif _box_is(space, -1.0, 1.0):
        units = True
    else:
        raise ValueError(
            "the model's action space is neither the torques in N·m "
            f"(Box(-{limits.tolist()}, {limits.tolist()})) nor Box(-1, 1): got {space!r}"
        )
    if unit_actions is not None and bool(unit_actions) != units:
        raise ValueError(
            f"unit_actions={unit_actions!r}, but the model's action space is {space!r}: "
            + ("its actions are in [-1, 1]" if units else "its actions are torques in N·m")
        )
    if normalize is None and hasattr(model, "get_vec_normalize_env"):
        normalize = model.get_vec_normalize_env()

    def act(obs):
        x = _observation(obs)
        if normalize is not None:
            x = normalize.normalize_obs(x)
        action, _ = model.predict(x, deterministic=True)
        u = _torques(action)
        if units:
            u = np.clip(u, -1.0, 1.0) * limits
        return u

    return act


def _as_policy(policy):
    """A callable from observations to the 6 torques: a Stable-Baselines3 model through
    ``sb3_policy``, anything else called as it is, its output read by ``_torques``."""
    if hasattr(policy, "predict") and not callable(policy):
        return sb3_policy(policy)
    if hasattr(policy, "reset"):
        return _Stateful(policy)
    return lambda obs: _torques(policy(obs))


class _Stateful:
    """A policy with a state: ``reset()`` passed on, its torques read by ``_torques``."""

    def __init__(self, policy):
        self.policy = policy

    def reset(self):
        self.policy.reset()

    def __call__(self, obs):
        return _torques(self.policy(obs))


def evaluate(policy, set="test", *, terrains=None, trials=5, seed=0, motor_noise=10.0, steps=700):
    """Scores ``policy`` by the paper's protocol, as ``eval`` does: the 10 fixed terrains
    of ``set`` (``train``, ``val`` or ``test``; or the named ``terrains``), ``trials``
    noisy trials on each with ``eval``'s motor-noise seeds for ``seed``, the project's
    success criterion. Returns ``eval``'s JSON report as a dict (``success_rate``,
    ``per_terrain``, ``mean_return``, ...).

    ``policy(observation) -> torques`` gets the 30 features (float64) and returns the 6
    torques in N·m (a numpy array, a list, a ``(1, 6)`` batch or a torch tensor). A
    Stable-Baselines3 model is scored through ``sb3_policy``: its ``VecNormalize`` (when
    the model holds one) and its actions rescaled from [−1, 1] when its action space
    says so. A policy with a ``reset()`` method carries a state (a recurrent net): its
    trials run one after another, each after ``reset()``. Without one it is called from
    the trials of every CPU at once (one thread per CPU).
    """
    core = _need_core()
    trials = _check_count("trials", trials, 1)
    seed = _check_count("seed", seed, 0)
    steps = _check_count("steps", steps, 1)
    report = core.evaluate(
        _as_policy(policy),
        set,
        terrains=terrains,
        trials=trials,
        seed=seed,
        motor_noise=float(motor_noise),
        steps=steps,
    )
    return json.loads(report)


class Policy:
    """A trained policy from its Burn checkpoint (``best.bpk`` with the ``policy.json``
    beside it), acting as it does in the Rust rollouts: ``policy(observation)`` gives the
    deterministic mean torques (N·m), a recurrent net's state carried from call to call
    until ``reset()``. Observations may be lists or any float dtype."""

    def __init__(self, path):
        path = os.fspath(path)
        if not os.path.isfile(path):
            raise FileNotFoundError(f"no policy checkpoint at {path}")
        self._core = _need_core().Policy(path)

    def reset(self):
        self._core.reset()

    def __call__(self, observation):
        return self._core(_observation(observation))

    def fresh(self):
        """A copy with its own recurrent state."""
        copy = object.__new__(Policy)
        copy._core = self._core.fresh()
        return copy

    @property
    def recurrent(self):
        return self._core.recurrent


if _core is not None:
    assert (_core.FEATURE_DIM, _core.ACTION_DIM) == (FEATURE_DIM, ACTION_DIM)
    terrain_names = _core.terrain_names
    try:
        register_envs()
    except ImportError:  # gymnasium absent: evaluate() and Policy still work
        pass
