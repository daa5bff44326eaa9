#!/usr/bin/env bash
# Installs PyTorch (2.15, the version the benchmarks' figures were measured with) into a
# virtual environment for experiments/bench/torch_phi.py:
#   experiments/bench/setup-torch.sh [VENV]   (default ~/.cache/gps-biped-torch)
# PyPI's Linux wheel is the CUDA build: its CUDA libraries come with it (about 2.5 GB);
# the benchmark runs on the CPU only. Never part of the tests or of CI.
set -euo pipefail
V=${1:-${XDG_CACHE_HOME:-$HOME/.cache}/gps-biped-torch}
python3 -m venv "$V"
"$V/bin/pip" install -q --upgrade pip
"$V/bin/pip" install -q "torch==2.15.*" numpy
"$V/bin/python" -c "import torch; print('torch', torch.__version__, 'in', '$V')"
