#!/bin/bash
# Issue 12's bars rerun after the minibatch fix of 2026-12-25 (an epoch is num_minibatches
# chunks of near-equal size, no 1-sample remainder); same usage as ../issue12_2026-12-25/run.sh.
exec env OUT=docs/results/issue12_2026-12-25e bash "$(dirname "$0")/../issue12_2026-12-25/run.sh" "$@"
