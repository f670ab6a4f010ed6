#!/bin/bash
# Tasks a, c and d at other GAE lambdas (commit da9fecf), greedy evaluation every 10:
# usage: lambda_cd.sh TASK EPISODES LAMBDA "SEEDS"; writes TASK_lamLAMBDA_sSEEDS.txt here.
cd "$(dirname "$0")/../../../.." && source scripts/env.sh >/dev/null 2>&1
T=$1; E=$2; L=$3; S=$4
python bench/bench_learning_bars.py --task $T --seeds $S --episodes $E --until-target \
  --set gae_lambda=$L > "$(dirname "$0")/${T}_lam${L}_s${S// /}.txt" 2>&1
