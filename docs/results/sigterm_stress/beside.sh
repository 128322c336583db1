#!/usr/bin/env bash
# another sweep beside the stress rounds: sweeps/smoke.yaml on its own 1-CPU local cluster, again and again
mkdir -p /tmp/bg_sweeps
cd "$(dirname "$0")/../../.."
i=0
while [ ! -f /tmp/stop_bg_sweeps ]; do
  i=$((i+1))
  .venv/bin/rma3c-ray sweep sweeps/smoke.yaml --num-cpus 1 --out /tmp/bg_sweeps/$i --tracking-uri sqlite:////tmp/bg_sweeps/m$i.db > /tmp/bg_sweeps/$i.log 2>&1
  echo "bg sweep $i ended with exit $? at $(date +%T)" >> /tmp/bg_sweeps/bg.log
done
