#!/bin/bash
# Zero-shot transfer (issue 11): every finished run of the given methods, evaluated with
# the project's command on the same 50 seeded episodes (seed 1000000 = EVAL_SEED, the
# first 50 of the abstract evaluation) in physics and in the abstract env.
# Resumable: an existing output file is skipped.
cd /work/main && source scripts/env.sh >/dev/null 2>&1
out=results/issue11/transfer
mkdir -p $out
for method in "$@"; do
  for run in results/issue11/runs/$method/seed*; do
    [ -f $run/DONE ] || continue
    name=$(echo $method | tr '/' '_')_$(basename $run)
    for env in abstract physics; do
      f=$out/${name}_$env.txt
      [ -s $f ] && grep -q "success rate" $f && continue
      s=$(date +%s)
      ./ocm evaluate --checkpoint $run --env $env --episodes 50 --seed 1000000 > $f.tmp 2>&1
      echo "wall_s: $(( $(date +%s) - s ))" >> $f.tmp
      mv $f.tmp $f
      echo "$(date -Is) $f $(grep 'success rate' $f)"
    done
  done
done
