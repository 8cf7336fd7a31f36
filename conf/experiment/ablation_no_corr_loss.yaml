# @package _global_
# python -m rnnpose.train +experiment=ablation_no_corr_loss   (compose: +experiment=[quickstart,ablation_no_corr_loss])
defaults:
  - override /ablation: no_corr_loss
