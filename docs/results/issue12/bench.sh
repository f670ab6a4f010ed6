#!/bin/bash
# Issue 12 learning bars of the default learner (bench/bench_learning_bars.py).
# usage: bench.sh TAG TASK EPISODES "SEEDS" [extra args]; writes bars_TAG.txt / .json
# (with the uptime load at start and end).
cd /work/main && source scripts/env.sh >/dev/null 2>&1
out=docs/results/issue12
tag=$1; task=$2; episodes=$3; seeds=$4; shift 4
{
  echo "# $(date -Is) start; uptime: $(uptime)"
  echo "# nice -n 10 python bench/bench_learning_bars.py --task $task --seeds $seeds --episodes $episodes $*"
  nice -n 10 timeout 2400 python bench/bench_learning_bars.py --task $task --seeds $seeds \
    --episodes $episodes --json $out/bars_$tag.json "$@"
  echo "# $(date -Is) end; uptime: $(uptime)"
} > $out/bars_$tag.txt 2>&1
