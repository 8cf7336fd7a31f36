# @package _global_
# The ground-truth field (Eq. 1 with T_gt) in place of the network, with the same crops,
# rendering cycles and LM solver (weights = foreground): the solver's ceiling. No learned parts.
defaults:
  - override /model/field: oracle
refiner:
  _target_: rnnpose.refiner.Refiner
  loop: ${model}
