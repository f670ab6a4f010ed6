#!/bin/bash
# Issue 12 rerun of docs/results/issue12_2026-12-25/transfer.sh with the learner of commit 2b1e6d7
# (GAE lambda 0.7; hindsight relabelling over the sync env too), writing here; same usage.
exec env OUT=docs/results/issue12_2026-12-25d bash "$(dirname "$0")/../issue12_2026-12-25/transfer.sh" "$@"
