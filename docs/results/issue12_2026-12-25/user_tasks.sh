#!/bin/bash
# Issue 12's example user tasks (docs/tasks.md), rerun on the machine of 2026-12-25 as
# docs/results/issue12_tasks: train the default learner with the task's default budget,
# then evaluate the final (best greedy) checkpoint greedily on 100 seeded episodes
# (seeds 10000.., the training's evaluation scenes) and on 100 held-out ones (20000..).
# usage: user_tasks.sh SEED TASK...   (TASK: a name under docs/examples/tasks/)
cd "$(dirname "$0")/../../.." && source scripts/env.sh >/dev/null 2>&1
out=${OUT:-docs/results/issue12_2026-12-25}/user_tasks
mkdir -p $out
seed=$1; shift
for task in "$@"; do
  run=${TMPDIR:-/tmp}/ocm_issue12_user_tasks/${task}_s$seed
  {
    echo "# $(date -Is) commit $(git rev-parse --short HEAD); uptime: $(uptime)"
    echo "# ./ocm train --task docs/examples/tasks/$task.yaml --seed $seed --run-dir $run --no-resume --quiet"
    s=$(date +%s)
    timeout 1800 ./ocm train --task docs/examples/tasks/$task.yaml --seed $seed --run-dir $run \
      --no-resume --quiet
    echo "rc: $? train_wall_s: $(( $(date +%s) - s ))"
    for eval_seed in 10000 20000; do
      echo "# ./ocm evaluate --checkpoint $run --episodes 100 --seed $eval_seed"
      timeout 900 ./ocm evaluate --checkpoint $run --episodes 100 --seed $eval_seed
      echo "rc: $?"
    done
    echo "# $(date -Is) end; uptime: $(uptime)"
  } > $out/${task}_s$seed.txt 2>&1
  cp "$run/evals.csv" "$out/${task}_s${seed}_evals.csv" 2>/dev/null
done
