# @package _global_
# OpenCV DIS optical flow between the rendered and the observed crop in place of the GRU, with
# the same crops, rendering cycles and LM solver (weights = foreground). No learned parts.
refiner:
  name: classical
model:
  flow_source: classical
  image_encoder: null
  update_block: null
  context_encoder: null
  descriptor_3d: null
  descriptor_2d: null
  similarity: null
