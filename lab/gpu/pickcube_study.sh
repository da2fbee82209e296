#!/usr/bin/env bash
# The end-to-end study on one task: a SAC expert, its top-15 % episodes as demos, then SAC against
# demos-prefill-bc-none with 4 seeds each. Restartable: run it again and every step resumes or is skipped.
#
#   bash lab/gpu/pickcube_study.sh            # PickCube-panda, expert 1M steps, study 100k steps
#   TASK=PointReach EXPERT_STEPS=6000 STEPS=6000 bash lab/gpu/pickcube_study.sh   # a CPU smoke run
#
# Env: TASK, ROBOT, EXPERT_STEPS, EXPERT_SEEDS, STEPS, SEEDS, RUNS (output root, default runs/study).
# Cost on one H100, estimated from benchmarks/results/update_throughput.json (not yet run there): the prefill
# arm is 500k vmapped updates of 4 seeds, about an hour; the SAC arm 100k, a few minutes; the expert 1M, ~25 min.
set -euo pipefail
TASK=${TASK:-PickCube}; ROBOT=${ROBOT:-panda}; RUNS=${RUNS:-runs/study}
EXPERT_STEPS=${EXPERT_STEPS:-1000000}; EXPERT_SEEDS=${EXPERT_SEEDS:-2}; STEPS=${STEPS:-100000}; SEEDS=${SEEDS:-4}
RDRL=${RDRL:-rdrl}
E=$RUNS/expert/$TASK-$ROBOT; D=$RUNS/demos/$TASK-$ROBOT.h5
mkdir -p "$RUNS/demos"

if [ -f "$E/buffer.h5" ]; then echo "expert: done ($E)"; else
  resume=(); [ -f "$E/run.json" ] && resume=(--resume)
  $RDRL expert --task "$TASK" --robot "$ROBOT" --steps "$EXPERT_STEPS" --seeds "$EXPERT_SEEDS" --out "$E" "${resume[@]}"
fi
[ -f "$D" ] || $RDRL demos --from "$E" --top 15 --out "$D"
resume=(); [ -d "$RUNS/sweep/$TASK-$ROBOT" ] && resume=(--resume)
$RDRL sweep --variants none-none-none-none demos-prefill-bc-none --settings "$TASK-$ROBOT" --demos "$D" \
    --seeds "$SEEDS" --steps "$STEPS" --out "$RUNS/sweep" "${resume[@]}"
echo "results: $RUNS/sweep/results.csv; figures and AUC tables: $RDRL report $RUNS/sweep/results.csv --out $RUNS/report"
