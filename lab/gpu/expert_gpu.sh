#!/usr/bin/env bash
# A study's RL expert and its demos on a GPU machine lent for minutes at a time (the paper's protocol: SAC until
# it succeeds, then the episodes of its replay buffer whose return is at least 90 % of the best, `--top 10`).
# Restartable: call it again on the same machine and the expert resumes from its checkpoint; once buffer.h5
# exists the demos are filtered from it, and OUT_DIR gets expert.tgz (the expert's log, run.json, curves,
# summary and its best seed's actor, `rdrl export-actor`) and the demo file with its .json.
#
#   TASK=PushCube ROBOT=panda STUDY=pushcube_panda_v1 DEADLINE=560 OUT_DIR=$OUT bash lab/gpu/expert_gpu.sh [WHEELS_DIR]
#
# Env: TASK, ROBOT, STEPS (99,840 = 10 evaluations of EVAL_EVERY=9,984), SEEDS (4; buffer.h5 holds the best seed's
# buffer), EVAL_ENVS (64), TOP (10), DEMOS (default demos/<task>-<robot>-expert.h5), RUNS (runs), STUDY (a study
# whose `demos` is DEMOS: its demos_sha256 is pinned to the new file when it has none yet).
# The demo file is made under RUNS (git-ignored, so a later call's copy of the working tree leaves it alone) and
# copied to DEMOS at every call.
set -o pipefail
TASK=${TASK:-PushCube}; ROBOT=${ROBOT:-panda}; STEPS=${STEPS:-99840}; SEEDS=${SEEDS:-4}
EVAL_ENVS=${EVAL_ENVS:-64}; EVAL_EVERY=${EVAL_EVERY:-9984}; TOP=${TOP:-10}; RUNS=${RUNS:-runs}; DEADLINE=${DEADLINE:-560}; STUDY=${STUDY:-}
OUT_DIR=${OUT_DIR:-runs/expert_gpu_out}
DEMOS=${DEMOS:-demos/$TASK-$ROBOT-expert.h5}
START=$(date +%s)
mkdir -p "$OUT_DIR" "$RUNS/demos"
# shellcheck source=lab/gpu/gpu_env.sh
source lab/gpu/gpu_env.sh "${1:-}"
E=$RUNS/expert/$TASK-$ROBOT
MADE=$RUNS/demos/$(basename "$DEMOS")
LOG="$RUNS/expert_log.txt"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader 2>/dev/null | tee -a "$LOG"
echo "== $(date +%T) JAX_DEFAULT_MATMUL_PRECISION=${JAX_DEFAULT_MATMUL_PRECISION:-unset}" | tee -a "$LOG"
if [ ! -f "$E/buffer.h5" ]; then
  resume=(); [ -f "$E/run.json" ] && resume=(--resume)
  minutes=$(python3 -c "print(round(($DEADLINE - ($(date +%s) - $START) - 45) / 60, 2))")
  python3 -m experiments.cli expert --task "$TASK" --robot "$ROBOT" --steps "$STEPS" --seeds "$SEEDS" \
    --eval-every "$EVAL_EVERY" --eval-envs "$EVAL_ENVS" --no-tensorboard --out "$E" --time-limit "$minutes" \
    "${resume[@]}" 2>&1 | tee -a "$LOG"
fi
if [ -f "$E/buffer.h5" ]; then
  [ -f "$MADE" ] || python3 -m experiments.cli demos --from "$E" --top "$TOP" --out "$MADE" 2>&1 | tee -a "$LOG"
  [ -f "$E/actor.npz" ] || python3 -m experiments.cli export-actor --run "$E" --out "$E/actor.npz" 2>&1 | tee -a "$LOG"
fi
if [ -f "$MADE" ]; then
  cp "$MADE" "$DEMOS"; cp "${MADE%.h5}.json" "${DEMOS%.h5}.json"
  cp "$DEMOS" "${DEMOS%.h5}.json" "$OUT_DIR"/
  if [ -n "$STUDY" ]; then  # pin the new file's hash in the study (only where none is pinned yet)
    python3 - "$STUDY" "$DEMOS" <<'PY' 2>&1 | tee -a "$LOG"
import pathlib, sys
from experiments.study import STUDIES, sha256
p, demos = STUDIES / f"{sys.argv[1]}.toml", sys.argv[2]
text = p.read_text()
if "demos_sha256" not in text and f'demos = "{demos}"' in text:
    text = text.replace(f'demos = "{demos}"', f'demos = "{demos}"\ndemos_sha256 = "{sha256(demos)}"')
    p.write_text(text)
    print(f"{p.name}: demos_sha256 pinned to {sha256(demos)}")
PY
  fi
fi
tar -czf "$OUT_DIR/expert.tgz" "$LOG" "$E"/run.json "$E"/curves.csv "$E"/summary.json "$E"/buffer.json \
  "$E"/actor.npz "$E"/actor.json 2>/dev/null
ls -la "$OUT_DIR" | tee -a "$LOG"
