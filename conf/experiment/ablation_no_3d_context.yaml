# @package _global_
# python -m rnnpose.train +experiment=ablation_no_3d_context   (compose: +experiment=[quickstart,ablation_no_3d_context])
defaults:
  - override /ablation: no_3d_context
