#!/bin/bash
# Issue 12's learning bars of the default learner rerun on the machine of 2026-12-25
# (AMD EPYC with AVX-512, 2 cores); the commit is written into each TAG.txt.
# usage: run.sh TAG TASK EPISODES "SEEDS" [extra args]; writes TAG.txt / TAG.json here.
cd "$(dirname "$0")/../../.." && source scripts/env.sh >/dev/null 2>&1
out=${OUT:-docs/results/issue12_2026-12-25}
tag=$1; task=$2; episodes=$3; seeds=$4; shift 4
{
  echo "# $(date -Is) start; uptime: $(uptime)"
  echo "# commit $(git rev-parse --short HEAD)$(git diff --quiet || echo ' + changes')"
  echo "# python bench/bench_learning_bars.py --task $task --seeds $seeds --episodes $episodes $*"
  timeout 2400 python bench/bench_learning_bars.py --task "$task" --seeds $seeds \
    --episodes "$episodes" --json "$out/$tag.json" "$@"
  echo "# $(date -Is) end; uptime: $(uptime)"
} > "$out/$tag.txt" 2>&1
