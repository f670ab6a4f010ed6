#!/bin/bash
# Issue 10's abstract-graph numbers of 2026-12-25, evening: the learner step with and
# without its ComputeReward (interleaved rounds), and where a RunSkill's server CPU goes
# under each server executor. Writes the outputs next to this script.
cd "$(dirname "$0")/../../.." && source scripts/env.sh >/dev/null 2>&1
out=docs/results/bench_2026-12-25c
stamp() { echo "# $(date -Is); uptime: $(uptime); commit $(git rev-parse --short HEAD)$(git diff --quiet || echo ' + changes')"; }
for round in 1 2; do
  { stamp; echo "# python bench/bench_graph.py --calls 300 --reward-calls 1000"
    python bench/bench_graph.py --calls 300 --reward-calls 1000; } > $out/bench_graph_$round.txt 2>&1
  { stamp; echo "# python bench/bench_graph.py --calls 300 --reward-calls 300 --without-reward"
    python bench/bench_graph.py --calls 300 --reward-calls 300 --without-reward; } \
    > $out/bench_graph_without_reward_$round.txt 2>&1
done
for ex in node single events; do
  { stamp; echo "# python bench/profile_skill_server.py --calls 1000 --only run --executor $ex"
    python bench/profile_skill_server.py --calls 1000 --only run --executor $ex; } \
    > $out/profile_skill_server_$ex.txt 2>&1
done
{ stamp; echo "# python bench/bench_rclpy_floor.py"; python bench/bench_rclpy_floor.py; } \
  > $out/bench_rclpy_floor.txt 2>&1
