"""Policies exported by ``export --model X.bpk --out X.safetensors``, rebuilt in numpy
(and in PyTorch when it is installed).

The file holds the network in PyTorch's layout (``torch.nn.Linear`` weights are
``[out, in]``) with its input and output normalization; the Rust side documents it in
``gps_biped::policy::export``. Softplus nets are stored as softplus nets.

    from gps_biped.policy import load
    policy = load("deep50.safetensors")
    state = policy.initial_state()
    torques, state = policy.act(features, state)   # features: the 30 task features

Only numpy is needed; the file is read without the ``safetensors`` package.
"""

import json
import struct

import numpy as np

_DTYPES = {"F32": np.float32, "F64": np.float64}


def read_safetensors(path):
    """The tensors (name → numpy array) and the metadata (str → str) of a file."""
    with open(path, "rb") as f:
        data = f.read()
    fault = f"{path} is not a SafeTensors file (export writes one: ``export --model X.bpk --out X.safetensors``; a Burn checkpoint loads with ``gps_biped.Policy``)"
    if len(data) < 8:
        raise ValueError(fault)
    (header_len,) = struct.unpack("<Q", data[:8])
    if header_len > len(data) - 8:
        raise ValueError(fault)
    try:
        header = json.loads(data[8 : 8 + header_len].decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise ValueError(fault) from None
    if not isinstance(header, dict):
        raise ValueError(fault)
    metadata = header.pop("__metadata__", {})
    body = data[8 + header_len :]
    tensors = {}
    for name, info in header.items():
        start, end = info["data_offsets"]
        if info["dtype"] not in _DTYPES:
            raise ValueError(f"{path}: tensor {name} has dtype {info['dtype']}, not F32 or F64")
        dtype = _DTYPES[info["dtype"]]
        tensors[name] = np.frombuffer(body[start:end], dtype=dtype).reshape(info["shape"])
    return tensors, metadata


def _softplus(x):
    return np.logaddexp(0.0, x)


def _relu(x):
    return np.maximum(x, 0.0)


class Policy:
    """A policy in numpy (float64): mean torques in N·m from the task's 30 features."""

    def __init__(self, tensors, metadata):
        if metadata.get("format") != "gps-biped-policy-1":
            raise ValueError(f"not a gps-biped policy file (format {metadata.get('format')!r})")
        self.architecture = metadata["architecture"]
        self.hidden = int(metadata["hidden"])
        self.activation = metadata["activation"]
        self.ignored_features = json.loads(metadata["ignored_features"])
        self.trained_on = json.loads(metadata["trained_on"]) if "trained_on" in metadata else None
        self.tensors = {k: v.astype(np.float64) for k, v in tensors.items()}
        self._unit = _softplus if self.activation == "softplus" else _relu

    def initial_state(self):
        """The recurrent state h₀ (an empty array for feed-forward nets)."""
        if self.architecture == "recurrent":
            return self.tensors["initial_state"].copy()
        return np.zeros(0)

    def normalize(self, features):
        t = self.tensors
        x = (np.asarray(features, dtype=np.float64) - t["normalization.feature_mean"]) / t[
            "normalization.feature_std"
        ]
        x[..., self.ignored_features] = 0.0
        return x

    def act(self, features, state):
        """The mean torques for one step's features (30 values, or a batch of them in its
        last axis), and the next recurrent state."""
        features = np.asarray(features, dtype=np.float64)
        if features.shape[-1:] != (self.tensors["normalization.feature_mean"].shape[0],):
            raise ValueError(
                f"features are {self.tensors['normalization.feature_mean'].shape[0]} values "
                f"in the last axis, got an array of shape {features.shape}"
            )
        t = self.tensors
        x = self.normalize(features)
        if self.architecture == "recurrent":
            state = self._unit(
                x @ t["input.weight"].T + state @ t["recurrent.weight"].T + t["input.bias"]
            )
            h = state
        else:
            h = x
            layer = 0
            while f"hidden.{layer}.weight" in t:
                h = self._unit(h @ t[f"hidden.{layer}.weight"].T + t[f"hidden.{layer}.bias"])
                layer += 1
        y = h @ t["output.weight"].T + t["output.bias"]
        return y * t["normalization.action_std"] + t["normalization.action_mean"], state

    def torque_std(self):
        """The output noise's standard deviation per torque, N·m."""
        return np.exp(self.tensors["log_std"]) * self.tensors["normalization.action_std"]

    def to_torch(self):
        """The same network as a ``torch.nn.Module`` (needs PyTorch)."""
        import torch

        return _torch_module(torch, self)


def load(path):
    """The policy in an exported file."""
    tensors, metadata = read_safetensors(path)
    return Policy(tensors, metadata)


def _torch_module(torch, policy):
    nn = torch.nn
    # softplus as log(1 + eˣ) everywhere, as the Rust net and the numpy export compute
    # it: nn.Softplus's default threshold (20) switches to the identity above it.
    if policy.activation == "softplus":
        def unit(x):
            return torch.logaddexp(x, torch.zeros_like(x))
    else:
        unit = nn.ReLU()
    t = {k: torch.tensor(v) for k, v in policy.tensors.items()}

    class Net(nn.Module):
        """Mean torques (N·m) from features, ``forward(features, state) -> (u, state)``."""

        def __init__(self):
            super().__init__()
            self.recurrent_net = policy.architecture == "recurrent"
            if self.recurrent_net:
                self.input = nn.Linear(t["input.weight"].shape[1], policy.hidden).double()
                self.recurrent = nn.Linear(policy.hidden, policy.hidden, bias=False).double()
                self.initial_state = nn.Parameter(t["initial_state"])
                with torch.no_grad():
                    self.input.weight.copy_(t["input.weight"])
                    self.input.bias.copy_(t["input.bias"])
                    self.recurrent.weight.copy_(t["recurrent.weight"])
            else:
                layers = []
                k = 0
                while f"hidden.{k}.weight" in t:
                    w = t[f"hidden.{k}.weight"]
                    layer = nn.Linear(w.shape[1], w.shape[0]).double()
                    with torch.no_grad():
                        layer.weight.copy_(w)
                        layer.bias.copy_(t[f"hidden.{k}.bias"])
                    layers.append(layer)
                    k += 1
                self.hidden = nn.ModuleList(layers)
            self.output = nn.Linear(policy.hidden, t["output.weight"].shape[0]).double()
            with torch.no_grad():
                self.output.weight.copy_(t["output.weight"])
                self.output.bias.copy_(t["output.bias"])
            self.log_std = nn.Parameter(t["log_std"])
            mask = torch.ones(t["normalization.feature_mean"].shape[0], dtype=torch.float64)
            mask[policy.ignored_features] = 0.0
            self.register_buffer("feature_mean", t["normalization.feature_mean"])
            self.register_buffer("feature_std", t["normalization.feature_std"])
            self.register_buffer("feature_mask", mask)
            self.register_buffer("action_mean", t["normalization.action_mean"])
            self.register_buffer("action_std", t["normalization.action_std"])

        def forward(self, features, state=None):
            x = (features - self.feature_mean) / self.feature_std * self.feature_mask
            if self.recurrent_net:
                if state is None:
                    state = self.initial_state
                state = unit(self.input(x) + self.recurrent(state))
                h = state
            else:
                h = x
                for layer in self.hidden:
                    h = unit(layer(h))
            return self.output(h) * self.action_std + self.action_mean, state

    return Net()
