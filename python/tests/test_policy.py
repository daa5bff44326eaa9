"""Exported policies rebuilt in numpy and in PyTorch: the same function (torch where it
is installed; CI has none and skips that test)."""

import numpy as np
import pytest

from gps_biped.policy import Policy, read_safetensors

RNG = np.random.default_rng(0)


def random_policy(arch, hidden=20, activation="softplus"):
    """A policy of the export's layout with weights large enough that many softplus
    inputs exceed 20, where ``nn.Softplus``'s default switches to the identity."""
    t = {
        "normalization.feature_mean": RNG.normal(size=30),
        "normalization.feature_std": np.abs(RNG.normal(size=30)) + 0.5,
        "normalization.action_mean": RNG.normal(size=6),
        "normalization.action_std": np.abs(RNG.normal(size=6)) + 1.0,
        "log_std": np.zeros(6),
        "output.weight": RNG.normal(size=(6, hidden)),
        "output.bias": RNG.normal(size=6),
    }
    if arch == "recurrent":
        t["input.weight"] = 8 * RNG.normal(size=(hidden, 30))
        t["input.bias"] = RNG.normal(size=hidden)
        t["recurrent.weight"] = RNG.normal(size=(hidden, hidden)) / hidden
        t["initial_state"] = RNG.normal(size=hidden)
    else:
        sizes = [30, hidden, hidden] if arch == "deep" else [30, hidden]
        for k, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
            t[f"hidden.{k}.weight"] = 8 * RNG.normal(size=(b, a))
            t[f"hidden.{k}.bias"] = RNG.normal(size=b)
    meta = {"format": "gps-biped-policy-1", "architecture": arch, "hidden": str(hidden),
            "activation": activation, "ignored_features": "[29]"}
    return Policy(t, meta)


@pytest.mark.parametrize("arch", ["shallow", "deep", "recurrent"])
def test_to_torch_is_the_numpy_network_where_softplus_inputs_exceed_20(arch):
    torch = pytest.importorskip("torch")
    policy = random_policy(arch)
    module = policy.to_torch()
    state, torch_state, worst, scale = policy.initial_state(), None, 0.0, 0.0
    for _ in range(40):
        x = RNG.normal(size=30) * 3
        u, state = policy.act(x, state)
        with torch.no_grad():
            tu, torch_state = module(torch.tensor(x), torch_state)
        worst = max(worst, float(np.abs(tu.numpy() - u).max()))
        scale = max(scale, float(np.abs(u).max()))
    # float64 both ways: rounding only (nn.Softplus's default differs by up to 1e-7 of
    # the output's scale here).
    assert worst <= 1e-12 * scale, (worst, scale)


def test_a_policy_rejects_features_of_the_wrong_size_and_takes_lists():
    policy = random_policy("shallow")
    u, _ = policy.act(list(np.zeros(30)), policy.initial_state())
    assert u.shape == (6,)
    with pytest.raises(ValueError, match="30 values in the last axis"):
        policy.act(np.zeros(29), policy.initial_state())


def test_a_file_that_is_not_safetensors_is_named_in_the_error(tmp_path):
    bad = tmp_path / "best.bpk"
    bad.write_bytes(b"\x93\xff\x00\x10 not a safetensors header at all")
    with pytest.raises(ValueError, match="best.bpk is not a SafeTensors file"):
        read_safetensors(bad)
