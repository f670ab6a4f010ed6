cd /work/main && source scripts/env.sh
uptime
timeout 2700 nice -n 10 ./ocm experiment --results /tmp/issue12/B --tasks d,c --seeds 1 --peers --only 'd/sb3_*-ocm,c/sb3_*-ocm' --peer-n-steps 256 --peer-eval-every 100 --workers 1 --no-plots
uptime
