# @package _global_
# python -m rnnpose.train +experiment=ablation_no_rect   (compose: +experiment=[quickstart,ablation_no_rect])
defaults:
  - override /ablation: no_rect
