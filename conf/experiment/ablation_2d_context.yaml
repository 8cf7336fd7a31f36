# @package _global_
# python -m rnnpose.train +experiment=ablation_2d_context   (compose: +experiment=[quickstart,ablation_2d_context])
# The ablation's config is included, not selected in the ablation group, so that experiments
# combine: +experiment=[quickstart,ablation_no_rect,ablation_no_lma] (or ablation=[no_rect,no_lma]).
defaults:
  - /ablation/2d_context
