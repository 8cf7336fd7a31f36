# @package _global_
# python -m rnnpose.train +experiment=ablation_study hydra.sweep.dir=logs/ablation_study/steps400
# The paper's ablation study (`tab:ablation`) at CPU scale on the main job's recipe (+experiment=
# quickstart, the duck): every ablation x two seeds, one multirun of 14 jobs (hydra.mode is
# MULTIRUN here: no -m needed). Each job is budgeted by steps, its held-out evaluation too, so that
# a busy machine changes the wall time, not the result; data.seed is fixed, so every job sees the
# same held-out and test sets (and the same baselines). The same command with the same
# hydra.sweep.dir resumes unfinished jobs (auto_resume) and returns the stored result of finished
# ones (a larger trainer.max_steps continues them).
#   ... trainer.max_steps=650                  another budget
#   ... seed=0,1,2 ablation=full,no_sim_score  other seeds or ablations (the command line wins)
#   ... hydra/launcher=local                   through submitit's local executor, one job at a time
#   python sweeps/occluded_test.py DIR         full and no_sim_score on an occluded test set
#   python sweeps/ablation_table.py DIR        the tables beside the paper's, and DIR/ablations.png
defaults:
  - quickstart
  - _self_

task_name: ablation_study

data:
  seed: 0                          # the same held-out and test sets in every job

trainer:
  max_steps: 400                   # the study's budget: steps, not minutes (as quickstart's)
  max_epochs: -1                   # steps alone end the training

callbacks:
  evaluation:
    every_n_train_steps: 100       # and when training ends

hydra:
  mode: MULTIRUN
  sweeper:
    params:
      ablation: glob(*)            # every conf/ablation/<name>.yaml
      seed: 0,1
    # Jobs launched together: submitit's local executor starts every job of a batch at once, so one
    # at a time where the launcher has no array parallelism (local, basic); SLURM: all of them as one
    # array that runs hydra.launcher.array_parallelism jobs at a time (a failed job stops no other).
    max_batch_size: ${sweep_batch:${oc.select:hydra.launcher.array_parallelism,null}}
  sweep:
    subdir: ${hydra.runtime.choices.ablation}_seed${seed}   # a job's folder names it (job numbers shift with the sweep)
