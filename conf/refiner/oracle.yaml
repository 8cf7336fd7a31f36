# @package _global_
# The ground-truth field (Eq. 1 with T_gt) in place of the GRU, with the same crops, rendering
# cycles, LM solver and weights = foreground: the solver's ceiling. No learned parts.
refiner:
  name: oracle
model:
  flow_source: oracle
  image_encoder: null
  update_block: null
  context_encoder: null
  descriptor_3d: null
  descriptor_2d: null
  similarity: null
