#!/usr/bin/env bash
# Builds the binaries the workers run and freezes a copy in runs/bin-acc/, so that a rebuild
# while the grid trains changes nothing under it (θ⁰'s cache is keyed by the build).
set -euo pipefail
cd "$(dirname "$0")/../../.."
cargo build --release --bins
mkdir -p runs/bin-acc runs/logs
for b in train grid eval bench ddp; do cp target/release/$b runs/bin-acc/$b.new && mv runs/bin-acc/$b.new runs/bin-acc/$b; done
git rev-parse --short HEAD > runs/bin-acc/COMMIT
echo "runs/bin-acc/ holds the build of $(cat runs/bin-acc/COMMIT)"
