# w/o C_t' rect.: the next iteration starts from the GRU's field, not the pose-rectified one.
no_rect:
  _target_: rnnpose.ablation.Ablation
  _recursive_: false
  implies:
    model.field.rectify: false
  paper:                     # its row of tab:ablation, for sweeps/ablation_table.py (not applied)
    row: 3                   # the table's order
    label: 'w/o C_t'' rect.'
    linemod: {add_s_0.02d: 44.68, add_s_0.05d: 82.25, add_s_0.1d: 96.00}            # (a) LINEMOD: ADD(-S), percent
