# w/o L_ma: no model alignment loss, so no gradient reaches the network through the LM solver.
no_lma:
  _target_: rnnpose.ablation.Ablation
  _recursive_: false
  implies:
    loss.w_ma: 0.0
  paper:                     # its row of tab:ablation, for sweeps/ablation_table.py (not applied)
    row: 2                   # the table's order
    label: 'w/o L_ma'
    linemod: {add_s_0.02d: 33.72, add_s_0.05d: 73.35, add_s_0.1d: 93.47}            # (a) LINEMOD: ADD(-S), percent
