cd /work/main && source scripts/env.sh
uptime
timeout 2700 nice -n 10 ./ocm experiment --results /tmp/issue12/A --tasks b,c,d --seeds 3 --improvements --peers --only '*/ocppo-ocm,b/sb3_*-ocm' --peer-n-steps 256 --workers 1 --no-plots
uptime
