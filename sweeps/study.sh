#!/usr/bin/env bash
# The learning study of rnnpose_small on a CPU (docs/learning_study.md): variants of the quickstart
# recipe, each for the budget the study used (12 minutes of training, trainer.max_time; the held-out
# set every 1.5 minutes: the quickstart is budgeted by steps now) with the same seeds, one after
# the other with nothing else on the machine. Each run directory (logs/study/<variant>_s<seed>)
# holds metrics.json (test set, training noise), metrics_paper_robust.json, curves.png.
#   bash sweeps/study.sh                 every variant, seed 0
#   bash sweeps/study.sh today onecycle  the named variants
#   SEEDS="0 1" bash sweeps/study.sh today winner
#   python sweeps/study_table.py logs/study
set -euo pipefail
cd "$(dirname "$0")/.."
export OMP_WAIT_POLICY=${OMP_WAIT_POLICY:-ACTIVE}  # every run alike (the entry points pick it from the load otherwise)
OUT=${OUT:-logs/study}
SEEDS=${SEEDS:-0}
# The study's budget: 12 minutes of training, whatever the steps; the held-out evaluation by the clock.
BUDGET="trainer.max_steps=2000 trainer.max_time=00:00:12:00 callbacks.evaluation.every_n_train_steps=null callbacks.evaluation.every_n_minutes=1.5"
mkdir -p "$OUT"

SEVEN="data.objects.names=null"  # the seven built-in objects (the quickstart before the study)
declare -A VARIANT=(
  [today]="$SEVEN"                                                  # the quickstart before the study
  [onecycle]="$SEVEN schedule=budget module.optimizer._target_=torch.optim.AdamW +module.optimizer.weight_decay=1e-4 module.optimizer.lr=1e-3"
  [budget]="$SEVEN schedule=budget"                                 # warm-up + cosine over the 12 minutes, lr 5e-4
  [curriculum]="$SEVEN +data.curriculum._target_=rnnpose.data_modules.synthetic.NoiseCurriculum +data.curriculum.start=0.3 +data.curriculum.samples=1500"
  [train1cycle]="$SEVEN model.num_cycles=1 model.eval_cycles=2"     # 1 cycle x 3 iterations in training, 2 x 3 refining
  [small]="$SEVEN data.patch_size=96 model.crop_size=64"
  [batch8]="$SEVEN data.batch_size=8"
  [one_object]=""                                                   # train and test on the duck alone: the quickstart now
  [lma20]="$SEVEN loss.w_ma=20"                                     # L_ma (metres) 20x: the pose loss as strong as L_corr
  [nosim]="$SEVEN ablation=no_sim_score"                            # uniform LM weights: no descriptors to learn first
)
ORDER=(today onecycle curriculum train1cycle small batch8 one_object lma20 nosim)
VARIANT[winner]=${WINNER:-}
names=("$@")
[ ${#names[@]} -gt 0 ] || names=("${ORDER[@]}")
for name in "${names[@]}"; do
  [ -v "VARIANT[$name]" ] || { echo "unknown variant $name (${ORDER[*]} winner)"; exit 2; }
  for seed in $SEEDS; do
    dir="$OUT/${name}_s${seed}"
    [ -f "$dir/metrics.json" ] && { echo "done already: $dir"; continue; }
    echo "== $name seed $seed: ${VARIANT[$name]}"
    # shellcheck disable=SC2086
    python -m rnnpose.train +experiment=quickstart seed="$seed" data.seed="$seed" logger=csv \
      hydra.run.dir="$dir" $BUDGET ${VARIANT[$name]} > "$dir.log" 2>&1 || { echo "failed: see $dir.log"; exit 1; }
    tail -n 12 "$dir.log"
  done
done
