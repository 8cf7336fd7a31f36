# w/o L_corr: no supervision of the correspondence fields.
no_corr_loss:
  _target_: rnnpose.ablation.Ablation
  _recursive_: false
  implies:
    loss.w_corr: 0.0
  paper:                     # its row of tab:ablation, for sweeps/ablation_table.py (not applied)
    row: 1                   # the table's order
    label: 'w/o correspondence loss'
    linemod: {add_s_0.02d: 21.85, add_s_0.05d: 60.83, add_s_0.1d: 85.27}            # (a) LINEMOD: ADD(-S), percent
