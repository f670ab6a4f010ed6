#!/bin/bash
# Issue 12 rerun of docs/results/issue12_2026-12-25/user_tasks.sh with the defaults of 2026-12-25
# (GAE lambda 0.7, target_kl 0.05; commit 0591e7b), writing here; same usage.
exec env OUT=docs/results/issue12_2026-12-25d bash "$(dirname "$0")/../issue12_2026-12-25/user_tasks.sh" "$@"
