# python -m rnnpose.train: the paper's training (Sec. 4.1) on synthetic renders of the
# built-in objects. Experiments compose on top (`experiment` is not in this list):
#   python -m rnnpose.train +experiment=quickstart
#   python -m rnnpose.train +experiment=[quickstart,ablation_no_rect]
#   python -m rnnpose.train -m 'ablation=glob(*)'        (every conf/ablation/<name>.yaml)
defaults:
  - data: synthetic
  - model: rnnpose
  - loss: rnnpose
  - ablation: full        # applied to the composed model and loss (rnnpose.ablation)
  - trainer: default
  - logger: wandb
  - callbacks: default
  - paths: default
  - hydra: default
  - schedule: cosine               # the LR schedule (module.scheduler): cosine, budget
  - optimizer: adam                # module.optimizer: adam (the paper's), rnnpose_code (its public code's, with schedule=budget)
  - _self_

# The LightningModule: the network, the loss and the renderer are passed in by rnnpose.train.
module:
  _target_: rnnpose.lightning_modules.rnnpose_module.RNNPoseModule
  seed: ${seed}                    # with the step and the rank: the descriptor loss's pixel sampling

renderer:                          # one per process; its EGL context is created on first use
  _target_: rnnpose.render.pyrender_backend.PyrenderRenderer

task_name: train
tags: []
seed: 0                            # global seed, and with step and rank the loss's sampling (data: data.seed)
ckpt_path: null                    # resume from this checkpoint (or "last": <run dir>/checkpoints/last.ckpt)
init_from: null                    # a checkpoint or weights file whose network weights start a new run (fine-tuning; optimiser, schedule and step afresh); a resume keeps the run's
auto_resume: true                  # a run directory with a checkpoint resumes from its newest (restart, SLURM requeue)
evaluate: true                     # evaluate on the test split at the end: table + metrics.json
eval_split: test
optimized_metric: add_s_0.1d       # mean metric returned to Hydra sweepers (e.g. hydra/sweeper=optuna), and the held-out one best.ckpt maximises
device: auto                       # device of the final evaluation
num_figures: 8                     # overlays/<object>.png of the final evaluation
final_baselines: [identity, classical]   # evaluated on the same test set, beside the trained network (and on the held-out set)
test_noises: {}                    # the test set again under these initial-pose noises (metrics_<name>.json)

# One training per run folder, checked before anything is written there (rnnpose.run_folder): the
# folder must be writable and not held by another training (run.lock), and a resume must train the
# same run (rnnpose.resume). .hydra/ is written by the guard after its checks, not by Hydra itself;
# Hydra's log file is opened at its first line, so that a refused command does not open it.
hydra:
  output_subdir: null
  callbacks:
    run_folder:
      _target_: rnnpose.run_folder.RunFolderGuard
      output_subdir: .hydra
  job_logging:
    handlers:
      file:
        delay: true
