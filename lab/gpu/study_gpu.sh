#!/usr/bin/env bash
# One stretch of a study on a GPU machine that is lent for minutes at a time: run the study's queue
# (`rdrl arm --next`) until DEADLINE seconds, each arm resuming from its checkpoint, and pack the ledger's new
# records and the logs into OUT_DIR. Call it again on the same machine and the interrupted arm resumes.
# The newest unfinished arm or part also goes into OUT_DIR/checkpoint (`rdrl checkpoint export`: its state in
# a few compressed files under 16 MiB, EXPORT_MIB in all), so that it can continue on another machine:
# FROM_CHECKPOINT=DIR (that folder brought back, e.g. carried in an ignored folder) imports it into the run
# directory it came from before the queue runs, and `--next` then continues it first.
#
#   STUDY=pickcube_panda_v1 DEADLINE=560 OUT_DIR=$OUT bash lab/gpu/study_gpu.sh [WHEELS_DIR]
#   BUDGET=24 ...           (device minutes this session has left, as the device tool's status says: an arm
#                            whose `rdrl plan` estimate does not fit what is left is skipped for the next that
#                            does, or run seed by seed where one seed fits (a part, experiments/seed_parts.py);
#                            an arm started on this machine is continued first; default: no budget)
#   ARM_FLAGS=--group ...   (on a host with several GPUs: the arms that share a program as one stacked job over
#                            the GPUs, experiments/arm_group.py)
#   FROM_CHECKPOINT=runs/carry/checkpoint ...   (an earlier call's OUT_DIR/checkpoint: continue that arm here)
#   ARMS="v1 v2 ..." ...    (these variants, in this order, instead of the study's queue order; one already in
#                            the ledger is passed over)
#   WORKERS=2 ...           (with ARMS: that many arm processes at once on the one GPU, each with 1/WORKERS of
#                            its memory, worker k taking arms k, k+WORKERS, ...: an arm at UTD 1 leaves the card
#                            mostly idle, so two share it)
#   EXPORT_MIB=60 ...       (the export's limit: 64 MiB come back in all, less the log and ledger.tgz; at most 4
#                            parts of 15 MiB + manifest.json, so OUT_DIR stays within 8 files; over it: not packed,
#                            the log says so. Measured at 40k PushCube steps: a seed part 10-18 MiB, a whole
#                            3-seed prefill + BC arm about 50 MiB)
#
# WHEELS_DIR: cp312 wheels of the physics stack (mujoco, mujoco-mjx, brax, ...) for a machine that has jax but
# not them; installed once per machine into /tmp/site. The XLA compilation cache in /tmp/jax_cache makes a
# resumed stretch skip most of the compile.
set -o pipefail
STUDY=${STUDY:-pickcube_panda_v1}
ARM_FLAGS=${ARM_FLAGS:-}
DEADLINE=${DEADLINE:-560}
BUDGET=${BUDGET:-}
OUT_DIR=${OUT_DIR:-runs/study_gpu_out}
FROM_CHECKPOINT=${FROM_CHECKPOINT:-}
ARMS=${ARMS:-}
WORKERS=${WORKERS:-1}
EXPORT_MIB=${EXPORT_MIB:-60}
START=$(date +%s)
mkdir -p "$OUT_DIR"
# shellcheck source=lab/gpu/gpu_env.sh
source lab/gpu/gpu_env.sh "${1:-}"
LOG="$OUT_DIR/study_log.txt"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee -a "$LOG"
python3 -m experiments.cli plan --study "$STUDY" 2>&1 | tee -a "$LOG"
if [ -n "$FROM_CHECKPOINT" ]; then  # into the run directory it was exported from (runs/studies/...)
  echo "== $(date +%T) rdrl checkpoint import $FROM_CHECKPOINT" | tee -a "$LOG"
  python3 -m experiments.cli checkpoint import "$FROM_CHECKPOINT" 2>&1 | tee -a "$LOG"
fi
left_s() { echo $(( DEADLINE - ($(date +%s) - START) )); }
arm_stretch() {  # ARM_SELECT... ; one `rdrl arm` stretch to the deadline; its output in $OUT_DIR/arm$WORKER.txt
  local left minutes budget_flags=()
  left=$(left_s)
  minutes=$(python3 -c "print(round(($left - 25) / 60, 2))")
  if [ -n "$BUDGET" ]; then  # what the session has left now, less a minute for the transfers of later calls
    budget_flags=(--budget-minutes "$(python3 -c "print(round($BUDGET - ($(date +%s) - $START) / 60 - 1, 2))")")
  fi
  echo "== $(date +%T) [$left s left] rdrl arm --study $STUDY $* $ARM_FLAGS ${budget_flags[*]} --time-limit $minutes" \
    | tee -a "$LOG"
  # shellcheck disable=SC2086  # ARM_FLAGS: zero or more flags
  timeout $(( left - 5 )) python3 -m experiments.cli arm --study "$STUDY" "$@" $ARM_FLAGS "${budget_flags[@]}" \
    --time-limit "$minutes" 2>&1 | tee "$OUT_DIR/arm$WORKER.txt" | sed -u "s/^/[w$WORKER] /" | tee -a "$LOG"
  return "${PIPESTATUS[0]}"
}
queue_worker() {  # WORKER: run the study's queue (--next) or this worker's share of ARMS until the deadline
  if [ -z "$ARMS" ]; then
    while [ "$(left_s)" -ge 100 ]; do
      arm_stretch --next; rc=$?
      grep -q "every arm is in the ledger\|claimed by another worker\|fits .* minutes (cheapest" \
        "$OUT_DIR/arm$WORKER.txt" && return 0
      [ "$rc" -eq 0 ] || { echo "== arm exited $rc" | tee -a "$LOG"; return 0; }
    done
  else
    local i=0 v
    for v in $ARMS; do
      i=$(( i + 1 ))
      [ $(( (i - 1) % WORKERS )) -eq "$WORKER" ] || continue
      while [ "$(left_s)" -ge 100 ]; do
        arm_stretch --variant "$v"; rc=$?
        [ "$rc" -eq 3 ] && continue  # stopped at its time limit before the deadline's margin: resume it
        [ "$rc" -eq 0 ] || echo "== [w$WORKER] arm $v exited $rc" | tee -a "$LOG"
        break
      done
    done
  fi
  echo "== [w$WORKER] $(left_s) s left: stopping here" | tee -a "$LOG"
}
if [ "$WORKERS" -gt 1 ]; then
  [ -n "$ARMS" ] || { echo "WORKERS needs ARMS (each worker takes its share of them)" | tee -a "$LOG"; exit 2; }
  # Each process takes its share of the GPU's memory instead of XLA's default 75 %.
  export XLA_PYTHON_CLIENT_MEM_FRACTION
  XLA_PYTHON_CLIENT_MEM_FRACTION=$(python3 -c "print(round(0.9 / $WORKERS, 2))")
fi
for (( WORKER = 0; WORKER < WORKERS; WORKER++ )); do
  queue_worker &
  sleep 2  # the workers' first ledger claims do not race
done
wait
rm -f "$OUT_DIR"/arm*.txt
rm -rf "$OUT_DIR/checkpoint"
echo "== $(date +%T) rdrl checkpoint export --study $STUDY $OUT_DIR/checkpoint --max-mib $EXPORT_MIB" | tee -a "$LOG"
python3 -m experiments.cli checkpoint export --study "$STUDY" "$OUT_DIR/checkpoint" --max-mib "$EXPORT_MIB" 2>&1 \
  | tee -a "$LOG"
tar -czf "$OUT_DIR/ledger.tgz" results/"$STUDY" runs/studies/"$STUDY"/*/*/stretches.jsonl \
  runs/studies/"$STUDY"/*/*/summary.json runs/studies/"$STUDY"/*/*/curves.csv \
  runs/studies/"$STUDY"/groups/*/*/*/stretches.jsonl runs/studies/"$STUDY"/groups/*/*/*/summary.json \
  runs/studies/"$STUDY"/groups/*/*/*/curves.csv 2>/dev/null
python3 -m experiments.cli plan --study "$STUDY" 2>&1 | tee -a "$LOG"
