#!/usr/bin/env bash
# commit-cell.sh GRIDFILE INDEX: reports the grid (`grid report`) and commits its record,
# the finished cell's success and the build that trained it in the message; and reports
# again, in the same commit, each grid whose `baseline` that record is, since their pairs
# read it. Serialized by
# /tmp/git.lock, which any other commit made while workers run should take too
# (flock /tmp/git.lock git commit ...). BIN names the frozen build that trained the cell
# (default runs/bin-acc).
set -euo pipefail
cd "$(dirname "$0")/../../.."
file=$1 idx=$2
exec 9>/tmp/git.lock
flock 9
bin=${BIN:-runs/bin-acc}
g=$bin/grid
# Reports read only the records, so a newer build may write them while the cells keep the
# build that trains them: runs/bin-report/grid where present (copied there by hand).
r=$g
[[ -x runs/bin-report/grid ]] && r=runs/bin-report/grid
record=$(python3 -c "import tomllib,sys; print(tomllib.load(open(sys.argv[1],'rb'))['record'])" "$file")
name=$(python3 -c "import tomllib,sys; print(tomllib.load(open(sys.argv[1],'rb'))['name'])" "$file")
id=$($g list "$file" | awk -v i="$idx" '$1==i {print $2; exit}')
[[ -n "$id" ]] || { echo "no cell $idx in $file"; exit 1; }
[[ -e "$record/cells/$id/result.json" ]] && git diff --quiet HEAD -- "$record/cells/$id" && git ls-files --error-unmatch "$record/cells/$id/result.json" >/dev/null 2>&1 && { echo "$id already committed"; exit 0; }
$r report "$file" > /dev/null
paths=("$record")
for other in experiments/grids/*.toml; do
  [[ "$other" -ef "$file" ]] && continue
  uses=$(python3 -c "import tomllib,sys; g=tomllib.load(open(sys.argv[1],'rb')); print(g.get('record','')) if g.get('baseline','').rstrip('/')==sys.argv[2].rstrip('/') else None" "$other" "$record" 2>/dev/null | grep -v '^None$' || true)
  if [[ -n "$uses" && -d "$uses" ]]; then $r report "$other" > /dev/null && paths+=("$uses"); fi
done
summary=$($g list "$file" | tail -1)
done_of=$(echo "$summary" | grep -oE '^[0-9]+ of [0-9]+|all [0-9]+' | head -1)
msg=$(python3 - "$record/cells/$id/result.json" "$name" "$done_of" <<'PY'
import json,sys
r=json.load(open(sys.argv[1])); i=r.get("initial_success",{})
f=lambda x: f"{x:.2f}"
print(f"{sys.argv[2]}: {r['id']}, {f(r['train_success'])}/{f(r['val_success'])}/{f(r['test_success'])} (θ⁰ {f(i['train'])}/{f(i['val'])}/{f(i['test'])}); {sys.argv[3]} cells")
PY
)
# The build that trained it (setup.sh's record), so a cell's numbers name their code.
if [[ -s $bin/COMMIT ]]; then msg="$msg; build $(cat "$bin/COMMIT")"; fi
git add -- "${paths[@]}"
git commit -q -m "$msg" -- "${paths[@]}"
echo "committed: $msg"
