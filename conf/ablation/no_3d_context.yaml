# w/o context: no context encoder; the GRU starts from a zero hidden state with no context input.
no_3d_context:
  _target_: rnnpose.ablation.Ablation
  _recursive_: false
  implies:
    model.field.context_mode: none
    model.field.context_encoder: null
    model.field.update_block.context_dim: 0
