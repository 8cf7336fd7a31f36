# @package _global_
# OpenCV DIS optical flow between the rendered and the observed crop in place of the network,
# with the same crops, rendering cycles and LM solver (weights = foreground). No learned parts.
defaults:
  - override /model/field: dis
refiner:
  _target_: rnnpose.refiner.Refiner
  loop: ${model}
