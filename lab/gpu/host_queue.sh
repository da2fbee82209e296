#!/usr/bin/env bash
# A study on one host of several GPUs, the "queued" way `rdrl plan --devices N` prices: one worker per GPU, each
# running `rdrl arm --next --group` again and again on its own GPU (CUDA_VISIBLE_DEVICES=k). A worker claims
# the group it runs (experiments/arm_group.py), so no two run the same; each group resumes from its checkpoint
# when called again on the same machine, and each arm is filed in the ledger when its group finishes.
#
#   STUDY=pickcube_panda_v1 DEADLINE=560 OUT_DIR=$OUT bash lab/gpu/host_queue.sh [WHEELS_DIR]
#
# GPUS (default: every GPU nvidia-smi lists) limits the workers. Logs: OUT_DIR/worker_<k>.txt.
set -o pipefail
STUDY=${STUDY:-pickcube_panda_v1}
DEADLINE=${DEADLINE:-560}
OUT_DIR=${OUT_DIR:-runs/host_queue_out}
START=$(date +%s)
mkdir -p "$OUT_DIR"
# shellcheck source=lab/gpu/gpu_env.sh
source lab/gpu/gpu_env.sh "${1:-}"
GPUS=${GPUS:-$(nvidia-smi --query-gpu=index --format=csv,noheader | tr '\n' ' ')}
echo "workers on GPUs: $GPUS" | tee "$OUT_DIR/host_queue_log.txt"
python3 -m experiments.cli plan --study "$STUDY" --devices "$(echo "$GPUS" | wc -w)" 2>&1 | tail -3 \
  | tee -a "$OUT_DIR/host_queue_log.txt"

worker() {  # GPU: claim and run groups until the deadline or until none is left
  local k=$1 log="$OUT_DIR/worker_$1.txt"
  while :; do
    local left=$(( DEADLINE - ($(date +%s) - START) ))
    if [ "$left" -lt 100 ]; then echo "== GPU $k: $left s left, stopping" >> "$log"; break; fi
    local minutes
    minutes=$(python3 -c "print(round(($left - 25) / 60, 2))")
    echo "== $(date +%T) GPU $k [$left s left] rdrl arm --study $STUDY --next --group --time-limit $minutes" >> "$log"
    CUDA_VISIBLE_DEVICES=$k timeout $(( left - 5 )) python3 -m experiments.cli arm --study "$STUDY" --next --group \
      --time-limit "$minutes" >> "$log" 2>&1
    local rc=$?
    tail -n 3 "$log" | grep -q "every arm is in the ledger\|claimed by another worker" && break
    [ "$rc" -eq 0 ] || { echo "== GPU $k: arm exited $rc" >> "$log"; break; }
  done
}
for k in $GPUS; do worker "$k" & done
wait
tar -czf "$OUT_DIR/ledger.tgz" results/"$STUDY" runs/studies/"$STUDY"/groups/*/*/*/stretches.jsonl \
  runs/studies/"$STUDY"/groups/*/*/*/summary.json runs/studies/"$STUDY"/groups/*/*/*/curves.csv 2>/dev/null
python3 -m experiments.cli plan --study "$STUDY" 2>&1 | tail -2 | tee -a "$OUT_DIR/host_queue_log.txt"
echo "total $(( $(date +%s) - START )) s" | tee -a "$OUT_DIR/host_queue_log.txt"
