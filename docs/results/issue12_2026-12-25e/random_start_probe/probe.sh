#!/bin/bash
# The random-start probe on this commit, then on this commit plus the relation token
# columns of ../../issue12_2026-12-25d/relations_not_kept/relations.patch (in a temporary
# worktree). Writes the outputs next to this script.
set -u
cd "$(dirname "$0")/../../../.." && source scripts/env.sh >/dev/null 2>&1
here=docs/results/issue12_2026-12-25e/random_start_probe
args=(--task b --seeds 0 1 2 3 4 --episodes 300 --eval-every 50
      --start-after pick:green_block,place:red_cube)
run() {  # tag, P, then the checkout to run in
  { echo "# $(date -Is); uptime: $(uptime)"; echo "# commit $(git rev-parse --short HEAD) $1"
    echo "# P=$2 K=3 probe_random_start.py ${args[*]}"
    (cd "$3" && P=$2 K=3 timeout 1800 python "$OLDPWD/$here/probe_random_start.py" "${args[@]}")
  } > "$here/$1.txt" 2>&1
}
run head_p0.5 0.5 .
wt=$(mktemp -d)/wt
git worktree add -q "$wt" HEAD
(cd "$wt" && git apply --3way docs/results/issue12_2026-12-25d/relations_not_kept/relations.patch \
   >/dev/null 2>&1; python - <<'PY'
p = 'ros2_ws/src/ocm_learner/ocm_learner/algos/ocppo.py'
s = open(p).read()
if '<<<<<<< ours\n' in s:  # keep this commit's start_after, the patch's change is older
    a = s.index('<<<<<<< ours\n'); m = s.index('=======\n', a)
    e = s.index('>>>>>>> theirs\n', m)
    s = s[:a] + s[a + len('<<<<<<< ours\n'):m] + s[e + len('>>>>>>> theirs\n'):]
    open(p, 'w').write(s)
PY
)
PYTHONPATH=$(ls -d "$wt"/ros2_ws/src/*/ | tr '\n' ':')$PYTHONPATH
export PYTHONPATH
run relations_p0.5 0.5 "$wt"
run relations_p0 0 "$wt"
git worktree remove --force "$wt"
