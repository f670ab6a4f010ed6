cd /work/main && source scripts/env.sh
uptime
timeout 2400 nice -n 10 ./ocm experiment --results /tmp/issue12/E --tasks c --seeds 1 --peers --only 'c/sb3_maskppo-ocm' --peer-n-steps 256 --peer-eval-every 100 --workers 1 --no-plots
uptime
