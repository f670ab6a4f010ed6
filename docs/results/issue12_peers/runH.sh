cd /work/main && source scripts/env.sh
uptime
for ts in d:0 c:1 d:1 c:2 d:2; do t=${ts%%:*}; s=${ts##*:}
  timeout 900 nice -n 10 ./ocm train --task $t --algo ocppo --seed $s --run-dir /tmp/issue12/H/${t}_s$s --set stop_success=0.95 --quiet
  echo "done $t seed $s rc $? $(date +%T)"
done
uptime
