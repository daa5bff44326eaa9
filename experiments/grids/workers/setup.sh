#!/usr/bin/env bash
# setup.sh [NAME]: builds the binaries the workers run and freezes a copy in runs/bin-NAME/
# (default runs/bin-acc/), so that a rebuild while the grid trains changes nothing under it
# (θ⁰'s cache is keyed by the build). Queue lines name another frozen build by bin=DIR.
set -euo pipefail
cd "$(dirname "$0")/../../.."
dir=runs/bin-${1:-acc}
cargo build --release --bins
mkdir -p "$dir" runs/logs
for b in train grid eval bench ddp; do cp target/release/$b "$dir/$b.new" && mv "$dir/$b.new" "$dir/$b"; done
git rev-parse --short HEAD > "$dir/COMMIT"
echo "$dir/ holds the build of $(cat "$dir/COMMIT")"
