#!/bin/bash
# Issue 12 rerun of docs/results/issue12_2026-12-25/transfer.sh with the learner of commit a310009
# (the actor without the cell frame, hindsight relabelling), writing here; same usage.
exec env OUT=docs/results/issue12_2026-12-25c bash "$(dirname "$0")/../issue12_2026-12-25/transfer.sh" "$@"
