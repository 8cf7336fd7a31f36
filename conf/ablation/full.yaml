# The full RNNPose: nothing switched off.
full:
  paper:                     # its row of tab:ablation, for sweeps/ablation_table.py (not applied)
    row: 7                   # the table's order
    label: 'Full (ours)'
    linemod: {add_s_0.02d: 50.39, add_s_0.05d: 85.56, add_s_0.1d: 97.37}            # (a) LINEMOD: ADD(-S), percent
    occlusion_linemod: {add_s_0.02d: 5.02, add_s_0.05d: 31.15, add_s_0.1d: 60.65}  # (b) Occlusion-LINEMOD
