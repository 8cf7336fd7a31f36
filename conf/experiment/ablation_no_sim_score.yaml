# @package _global_
# python -m rnnpose.train +experiment=ablation_no_sim_score   (compose: +experiment=[quickstart,ablation_no_sim_score])
defaults:
  - override /ablation: no_sim_score
