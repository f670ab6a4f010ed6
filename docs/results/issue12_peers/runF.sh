cd /work/main && source scripts/env.sh
uptime
timeout 2400 nice -n 10 ./ocm experiment --results /tmp/issue12/F --tasks b --seeds 3 --peers --only 'b/sb3_maskppo-ocm' --peer-n-steps 256 --workers 1 --no-plots
uptime
