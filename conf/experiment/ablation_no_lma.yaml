# @package _global_
# python -m rnnpose.train +experiment=ablation_no_lma   (compose: +experiment=[quickstart,ablation_no_lma])
defaults:
  - override /ablation: no_lma
