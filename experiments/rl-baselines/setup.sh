#!/usr/bin/env bash
# The RL baselines' own setup (never part of the README's two commands or of CI):
# a virtual environment with PyTorch, Stable-Baselines3, sb3-contrib and this project's
# Python package, in ${VENV:-runs/rl-venv}. PyPI carries only the CUDA build of torch for
# linux x86_64; it runs on the CPU, and its CUDA runtime libraries are installed only so
# that it imports (about 2.3 GB downloaded).
set -euo pipefail
cd "$(dirname "$0")/../.."
V=${VENV:-runs/rl-venv}
python3 -m venv "$V"
P="$V/bin/pip"
"$P" install -q --upgrade pip
"$P" install -q --no-deps torch==2.15.0 \
  'nvidia-cuda-runtime==13.2.86.*' 'nvidia-cuda-cupti==13.2.86.*' 'nvidia-cuda-nvrtc==13.2.86.*' \
  'nvidia-cublas==13.4.1.3.*' 'nvidia-cufft==12.2.0.57.*' 'nvidia-cufile==1.17.1.22.*' \
  'nvidia-cusparse==12.7.10.12.*' 'nvidia-nvjitlink>=13.2.86,<14' 'nvidia-cudnn-cu13==9.26.0.51' \
  'nvidia-cusparselt-cu13==0.8.1' 'nvidia-nccl-cu13==2.30.7' 'nvidia-nvshmem-cu13==3.7.2'
"$P" install -q filelock 'typing-extensions>=4.13.0' 'setuptools>=77.0.3' 'sympy>=1.13.3' \
  'networkx>=2.5.1' jinja2 'fsspec>=0.8.5'
"$P" install -q './python[baselines]'
"$V/bin/python" -c "import torch, stable_baselines3, sb3_contrib, gps_biped; print('torch', torch.__version__, 'sb3', stable_baselines3.__version__)"
echo "then: $V/bin/python -m gps_biped.baselines train --algo ppo --seed 0 --budget 1260000 --out runs/rl/ppo-1.26M-s0"
