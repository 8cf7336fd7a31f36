# 2D context: RAFT's context encoder on the rendered image instead of rendered 3D (KPConv) context.
2d_context:
  _target_: rnnpose.ablation.Ablation
  _recursive_: false
  implies:
    model.field.context_mode: 2d
    model.field.context_encoder:
      _target_: rnnpose.models.encoder.ContextEncoder2D
      hidden_dim: ${model.field.update_block.hidden_dim}
      context_dim: ${model.field.update_block.context_dim}
      channels: ${model.field.image_encoder.channels}
      norm: batch                  # RAFT's context network uses batch norm
  paper:                     # its row of tab:ablation, for sweeps/ablation_table.py (not applied)
    row: 5                   # the table's order
    label: 'w/ 2D context'
    linemod: {add_s_0.02d: 47.44, add_s_0.05d: 83.91, add_s_0.1d: 96.17}            # (a) LINEMOD: ADD(-S), percent
