#!/bin/bash
# The task-b screen of 2026-12-25 (commit da9fecf: GAE lambda 0.95 by default), seeds 0-39,
# greedy evaluation every 5 episodes; one line per setting (median, min, max of the
# episodes to 95% greedy success). Written to sweep_b_s0-39.txt.
cd "$(dirname "$0")/../../../.." && source scripts/env.sh >/dev/null 2>&1
for s in "" "gae_lambda=0.8" "gae_lambda=0.9" "gae_lambda=0.6" "update_epochs=4" \
    "update_epochs=12" "num_minibatches=1" "num_minibatches=4" "hidden_size=128" \
    "learning_rate=5e-3" "learning_rate=2e-3" "ent_coef=0.0" "ent_coef=0.03" "num_envs=2" \
    "num_envs=8" "num_steps=10" "clip_coef=0.3" "max_grad_norm=1.0" "value_norm=false" \
    "critic_learning_rate=1e-2" "gae_lambda=0.3" "gae_lambda=0.5" "gae_lambda=0.7" \
    "gae_lambda=0.0"; do
  args=""; for kv in $s; do args="$args --set $kv"; done
  r=$(python bench/bench_learning_bars.py --task b --seeds $(seq -s ' ' 0 39) --episodes 300 \
      --eval-every 5 --until-target $args 2>&1 | grep median)
  echo "$s :: $r" | sed -E 's/paper-style.*//'
done
