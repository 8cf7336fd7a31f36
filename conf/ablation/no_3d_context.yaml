# w/o context: no context encoder; the GRU starts from a zero hidden state with no context input.
no_3d_context:
  _target_: rnnpose.ablation.Ablation
  _recursive_: false
  implies:
    model.field.context_mode: none
    model.field.context_encoder: null
    model.field.update_block.context_dim: 0
  paper:                     # its row of tab:ablation, for sweeps/ablation_table.py (not applied)
    row: 4                   # the table's order
    label: 'w/o 3D context'
    linemod: {add_s_0.02d: 44.82, add_s_0.05d: 82.93, add_s_0.1d: 95.93}            # (a) LINEMOD: ADD(-S), percent
