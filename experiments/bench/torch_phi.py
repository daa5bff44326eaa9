#!/usr/bin/env python3
"""Φ and its gradient in PyTorch (CPU, f32), the other side of `bench gps`.

The GPS objective of src/gps/objective.rs at the paper's scale: N trajectories × T steps
(1800 × 700 = 1.26 M samples), 30 features in, 6 torques out. Per step t and sample i,

    log π_t^i = log N(u_t^i | μ_θ(x_t^i), diag(σ)²)          σ = exp(log_std), learned
    c_t^i     = Σ_{t' ≤ t} log π_t'^i − log q_t^i              log q fixed (cumulative)
    w_t^i     = softmax_i(c_t^i)                                one terrain's samples
    Φ         = Σ_t [ Σ_i w_t^i r_t^i + w_r log (1/N Σ_i exp c_t^i) ]

and the timed step is Φ's forward pass and the backward pass of −Φ. The networks have
softplus hidden units and a linear output; a recurrent net h_t = softplus(W x_t + U
h_{t−1} + b), u_t = V h_t + c is backpropagated through all T steps. The samples are
synthetic (fixed by a seed) with log q drawn so that the weights collapse onto a few
samples, as a training's do, which makes many f32 gradients subnormal: `--denormals
flush` (the default, as `bench gps --flush-denormals`) sets FTZ/DAZ first.

    python experiments/bench/torch_phi.py [--archs deep50 rnn50 …] [--reps 5] [--json out.json]

Prints one line per net and, with --json, {"torch", "denormals", "threads", "results":
[{"arch", "min_s", "median_s", "times", "phi"}]}. PyTorch: experiments/bench/setup-torch.sh.
"""
import argparse
import json
import math
import statistics
import sys
import time

import torch
import torch.nn.functional as F

FEATURES, TORQUES = 30, 6
NETWORKS = {
    "shallow50": ("feedforward", [50]),
    "shallow100": ("feedforward", [100]),
    "deep20": ("feedforward", [20, 20]),
    "deep50": ("feedforward", [50, 50]),
    "rnn20": ("recurrent", [20]),
    "rnn50": ("recurrent", [50]),
}


class FeedForward(torch.nn.Module):
    def __init__(self, hidden):
        super().__init__()
        sizes = [FEATURES] + hidden + [TORQUES]
        self.layers = torch.nn.ModuleList(
            torch.nn.Linear(a, b) for a, b in zip(sizes[:-1], sizes[1:]))

    def forward(self, x):  # x: [T, N, FEATURES] -> [T, N, TORQUES]
        for layer in self.layers[:-1]:
            x = F.softplus(layer(x))
        return self.layers[-1](x)


class Recurrent(torch.nn.Module):
    def __init__(self, hidden):
        super().__init__()
        (h,) = hidden
        self.input = torch.nn.Linear(FEATURES, h)
        self.recurrent = torch.nn.Linear(h, h, bias=False)
        self.output = torch.nn.Linear(h, TORQUES)

    def forward(self, x):
        drive = self.input(x).unbind(0)  # W x_t + b for every step at once
        h = F.softplus(drive[0])
        states = [h]
        for d in drive[1:]:
            h = F.softplus(d + self.recurrent(h))
            states.append(h)
        return self.output(torch.stack(states))


def phi(net, log_std, x, u, log_q, r, w_r):
    """The objective, to be maximized."""
    n = x.shape[1]
    z = (u - net(x)) * torch.exp(-log_std)
    log_pi = -0.5 * (z * z).sum(-1) - log_std.sum() - 0.5 * TORQUES * math.log(2 * math.pi)
    c = torch.cumsum(log_pi, 0) - log_q
    w = torch.softmax(c, dim=1)
    return (w * r).sum() + w_r * (torch.logsumexp(c, dim=1) - math.log(n)).sum()


def samples(steps, count, seed):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(steps, count, FEATURES, generator=g)
    u = 0.5 * torch.randn(steps, count, TORQUES, generator=g)
    # A cumulative log density whose per-step spread makes the weights degenerate.
    log_q = torch.cumsum(-0.5 * TORQUES * (1 + math.log(2 * math.pi))
                         + 0.1 * torch.randn(steps, count, generator=g), 0)
    r = torch.randn(steps, count, generator=g)
    return x, u, log_q, r


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--archs", nargs="*", default=list(NETWORKS), choices=list(NETWORKS))
    ap.add_argument("--trajectories", type=int, default=1800)
    ap.add_argument("--steps", type=int, default=700)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--warmup", type=int, default=1)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--w-r", type=float, default=1e-2)
    ap.add_argument("--denormals", choices=["flush", "keep"], default="flush")
    ap.add_argument("--json")
    a = ap.parse_args(argv)
    # Before any parallel work: worker threads copy this thread's FTZ/DAZ when created.
    if a.denormals == "flush" and not torch.set_flush_denormal(True):
        sys.exit("this CPU cannot flush denormals (FTZ/DAZ)")
    torch.set_num_threads(a.threads)
    x, u, log_q, r = samples(a.steps, a.trajectories, seed=0)
    results = []
    for name in a.archs:
        kind, hidden = NETWORKS[name]
        torch.manual_seed(1 + list(NETWORKS).index(name))
        net = (FeedForward if kind == "feedforward" else Recurrent)(hidden)
        log_std = torch.full((TORQUES,), -0.5, requires_grad=True)
        params = list(net.parameters()) + [log_std]
        times = []
        for rep in range(a.warmup + a.reps):
            for p in params:
                p.grad = None
            start = time.perf_counter()
            value = phi(net, log_std, x, u, log_q, r, a.w_r)
            (-value).backward()
            seconds = time.perf_counter() - start
            if not (torch.isfinite(value) and all(torch.isfinite(p.grad).all() for p in params)):
                sys.exit(f"{name}: Φ or its gradient is not finite")
            if rep >= a.warmup:
                times.append(seconds)
        row = {"arch": name, "min_s": min(times), "median_s": statistics.median(times),
               "times": times, "phi": value.item()}
        results.append(row)
        print(f"{name:<11} min {row['min_s']:.3f} s  median {row['median_s']:.3f} s", flush=True)
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"torch": torch.__version__, "denormals": a.denormals,
                       "threads": a.threads, "results": results}, f, indent=1)


if __name__ == "__main__":
    main()
