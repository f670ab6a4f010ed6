cd /work/main && source scripts/env.sh
uptime
timeout 2400 nice -n 10 ./ocm experiment --results /tmp/issue12/C --tasks d --seeds 1 --peers --only 'd/sb3_maskppo-ocm' --peer-n-steps 256 --peer-eval-every 100 --workers 1 --no-plots
uptime
