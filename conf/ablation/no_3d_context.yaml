# @package _global_
# w/o context: no context encoder; the GRU starts from a zero hidden state with no context input.
model:
  field:
    context_mode: none
    context_encoder: null
    update_block:
      context_dim: 0
