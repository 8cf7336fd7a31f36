# @package _global_
# 2D context: RAFT's context encoder on the rendered image instead of rendered 3D (KPConv) context.
defaults:
  - reset/context_encoder          # drop the 3D encoder's keys first, so that this one replaces it
  - _self_

model:
  field:
    context_mode: 2d
    context_encoder:
      _target_: rnnpose.models.encoder.ContextEncoder2D
      hidden_dim: ${..update_block.hidden_dim}
      context_dim: ${..update_block.context_dim}
      channels: ${..image_encoder.channels}
      norm: batch                  # RAFT's context network uses batch norm
