# @package _global_
# w/o context: no context encoder; the GRU starts from a zero hidden state with no context input.
model:
  context_mode: none
  context_dim: 0
  context_encoder: null
