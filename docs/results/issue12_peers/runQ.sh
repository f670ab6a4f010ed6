# Peers on c and d, seeds 0-2, on a quieter machine (2026-12-15, load about 2).
cd /work/main && source scripts/env.sh
uptime
timeout 2400 nice -n 10 ./ocm experiment --results /tmp/issue12/Q --tasks d,c --seeds 3 --peers --only 'd/sb3_maskppo-ocm,c/sb3_maskppo-ocm' --peer-n-steps 256 --peer-eval-every 100 --workers 1 --no-plots
uptime
