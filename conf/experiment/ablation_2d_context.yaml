# @package _global_
# python -m rnnpose.train +experiment=ablation_2d_context   (compose: +experiment=[quickstart,ablation_2d_context])
defaults:
  - override /ablation: 2d_context
