#!/bin/bash
# Issue 11 reruns of the paper grid, task d first. Resumable: rerun this script to continue.
# A run that fails (e.g. the workspace was being rebuilt when it started) is retried.
cd /work/main && source scripts/env.sh >/dev/null 2>&1
for tasks in d b c a; do
  for attempt in 1 2 3; do
    echo "=== $(date -Is) start --tasks $tasks (attempt $attempt)"
    s=$(date +%s)
    python -m ocm_experiment --results results/issue11 --tasks $tasks --no-plots
    rc=$?
    echo "=== $(date -Is) end --tasks $tasks rc=$rc wall=$(( $(date +%s) - s )) s"
    [ $rc -eq 0 ] && break
    [ $rc -eq 130 ] && exit 130
    sleep 30
  done
done
