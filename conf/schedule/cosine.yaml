# @package module.scheduler
# Cosine annealing over all training steps (the trainer's), no warm-up.
_target_: rnnpose.lightning_modules.schedules.CosineSchedule
_partial_: true
eta_min: 0.0
