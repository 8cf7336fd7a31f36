# @package module.scheduler
# Cosine annealing over all training steps (T_max filled in from the trainer), no warm-up.
_target_: torch.optim.lr_scheduler.CosineAnnealingLR
_partial_: true
eta_min: 0.0
