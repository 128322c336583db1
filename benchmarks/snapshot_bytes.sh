#!/bin/bash
# Bytes each run-directory snapshot sends to MLflow (issue "Cluster hygiene", item 7), at a base commit and at
# this working tree, on the same training: MADDPG cn, 800 episodes, a checkpoint every 8 iterations (8000
# buffer rows), --snapshots. Prints each side's snapshot_bytes per checkpoint and its top-level artifacts.
#   bash benchmarks/snapshot_bytes.sh [BASE_COMMIT]   (default 2162ae8: before next_obs went by reference)
set -euo pipefail
base=${1:-2162ae8}
here=$(cd "$(dirname "$0")/.." && pwd)
py=${PYTHON:-$here/.venv/bin/python}
work=$(mktemp -d)
trap 'git -C "$here" worktree remove --force "$work/src_base" >/dev/null 2>&1 || true; rm -rf "$work"' EXIT
git -C "$here" worktree add --detach "$work/src_base" "$base" >/dev/null 2>&1
for side in base head; do
  src=$([ $side = base ] && echo "$work/src_base" || echo "$here")
  mkdir "$work/$side"
  (cd "$work/$side" && PYTHONPATH=$src "$py" -m rma3c_ray.cli train --algo maddpg --env cn --episodes 800 \
     --seed 0 --checkpoint-every 8 --snapshots --num-cpus 1 --tracking-uri "sqlite:///$work/$side/mlflow.db" \
     --json > out.json 2> err.log) || { tail -n 5 "$work/$side/err.log"; exit 1; }
  PYTHONPATH=$src "$py" - "$work/$side" "$side" <<'PY'
import json, sys
from mlflow.tracking import MlflowClient
d, side = sys.argv[1:]
run = json.load(open(f"{d}/out.json"))["run_id"]
c = MlflowClient(f"sqlite:///{d}/mlflow.db")
sizes = sorted((m.step, int(m.value)) for m in c.get_metric_history(run, "snapshot_bytes"))
print(f"{side}: " + ", ".join(f"ckpt {s}: {b / 1e6:.2f} MB" for s, b in sizes)
      + f"; per buffer row {(sizes[-1][1] - sizes[0][1]) / ((sizes[-1][0] - sizes[0][0]) * 1000):.0f} B"
      + f"; artifacts {sorted(a.path for a in c.list_artifacts(run))}")
PY
done
