# @package module.scheduler
# Warm-up (1%, the RNNPose code's one-cycle) and cosine decay over whichever of trainer.max_steps
# and trainer.max_time ends first, so a run that the clock stops still anneals.
_target_: rnnpose.lightning_modules.schedules.BudgetSchedule
_partial_: true
warmup: 0.01
final: 0.0
start: 0.0                         # the LR factor the warm-up starts from (the RNNPose code's one-cycle: 0.1)
