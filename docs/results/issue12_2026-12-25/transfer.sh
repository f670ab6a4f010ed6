#!/bin/bash
# Issue 12 zero-shot transfer, rerun on the machine of 2026-12-25 as
# docs/results/issue12/transfer.sh: train the default learner (ocppo) on seed 0 until a
# greedy evaluation reaches 100%, then evaluate the run's best greedy checkpoint on 50
# seeded episodes (seed 1000000) in the abstract env and in physics (the PyBullet UR5).
# usage: transfer.sh TASK EPISODES PHYSICS_EPISODES [--set ...]
cd "$(dirname "$0")/../../.." && source scripts/env.sh >/dev/null 2>&1
out=${OUT:-docs/results/issue12_2026-12-25}/transfer
mkdir -p $out
task=$1; episodes=$2; phys=$3; shift 3
run=${TMPDIR:-/tmp}/ocm_issue12_transfer/${task}_ocppo_s0
{
  echo "# $(date -Is) commit $(git rev-parse --short HEAD); uptime: $(uptime)"
  echo "# ./ocm train --task $task --seed 0 --episodes $episodes --run-dir $run --set stop_success=1.0 $*"
  s=$(date +%s)
  timeout 900 ./ocm train --task $task --seed 0 --episodes $episodes --run-dir $run \
    --no-resume --quiet --set stop_success=1.0 "$@"
  echo "rc: $? train_wall_s: $(( $(date +%s) - s ))"
} > $out/train_$task.txt 2>&1
for env in abstract physics; do
  n=50; [ $env = physics ] && n=$phys
  f=$out/${task}_seed0_$env.txt
  s=$(date +%s)
  { echo "# $(date -Is) uptime: $(uptime)"
    echo "# ./ocm evaluate --checkpoint $run --env $env --episodes $n --seed 1000000"
    timeout 1800 ./ocm evaluate --checkpoint $run --env $env --episodes $n --seed 1000000
    echo "rc: $? wall_s: $(( $(date +%s) - s ))"; } > $f 2>&1
done
