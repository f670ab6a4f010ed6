cd /work/main && source scripts/env.sh
uptime
timeout 2400 nice -n 10 ./ocm experiment --results /tmp/issue12/G --tasks b --seeds 3 --peers --only 'b/sb3_ppo-ocm' --peer-n-steps 256 --workers 1 --no-plots
uptime
