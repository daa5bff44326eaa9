"""gps-biped from Python.

- ``gymnasium.make("GpsBiped-v0", terrain=..., motor_noise=10.0, ...)``: the biped on
  the project's terrains as a Gymnasium environment (``gps_biped.env``), on the Rust
  simulator and rollout.
- ``gps_biped.evaluate(policy, set="test")``: the paper's evaluation protocol, exactly
  as ``eval`` runs it, for any Python policy (features in, torques out).
- ``gps_biped.Policy("models/…/best.bpk")``: a trained network from its Burn
  checkpoint, acting as it does in the Rust rollouts.
- ``gps_biped.policy``: policies exported by ``export`` (SafeTensors), in numpy or
  PyTorch; needs only numpy, not the compiled extension.

Install with ``pip install ./python`` from the repository (it builds the extension with
maturin).
"""

import json

try:
    from . import _core
except ImportError:  # the source tree without the extension: gps_biped.policy alone
    _core = None

ENV_ID = "GpsBiped-v0"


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


def _as_policy(policy):
    """A callable from observations to torques: the policy itself, or a
    Stable-Baselines3 model's deterministic ``predict``."""
    if hasattr(policy, "predict") and not callable(policy):
        return lambda obs: policy.predict(obs, deterministic=True)[0]
    return policy


def evaluate(policy, set="test", *, terrains=None, trials=5, seed=0, motor_noise=10.0, steps=700):
    """Scores ``policy`` by the paper's protocol, as ``eval`` does: the 10 fixed terrains
    of ``set`` (``train``, ``val`` or ``test``; or the named ``terrains``), ``trials``
    noisy trials on each with ``eval``'s motor-noise seeds for ``seed``, the project's
    success criterion. Returns ``eval``'s JSON report as a dict (``success_rate``,
    ``per_terrain``, ``mean_return``, ...).

    ``policy(observation) -> torques`` gets the 30 features (float64) and returns the 6
    torques in N·m. A policy with a ``reset()`` method carries a state (a recurrent
    net): its trials run one after another, each after ``reset()``. Without one it is
    called from the trials of every CPU at once (one thread per CPU).
    """
    core = _need_core()
    report = core.evaluate(
        _as_policy(policy),
        set,
        terrains=terrains,
        trials=trials,
        seed=seed,
        motor_noise=motor_noise,
        steps=steps,
    )
    return json.loads(report)


if _core is not None:
    Policy = _core.Policy
    terrain_names = _core.terrain_names
    try:
        register_envs()
    except ImportError:  # gymnasium absent: evaluate() and Policy still work
        pass
