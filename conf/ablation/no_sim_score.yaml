# w/o similarity score: the LM weights every foreground pixel equally; no descriptors, no L_desc.
no_sim_score:
  _target_: rnnpose.ablation.Ablation
  _recursive_: false
  implies:
    model.field.similarity.disabled: true
    model.field.descriptor_3d: null
    model.field.descriptor_2d: null
    loss.w_desc: 0.0
  paper:                     # its row of tab:ablation, for sweeps/ablation_table.py (not applied)
    row: 6                   # the table's order
    label: 'w/o similarity score'
    occlusion_linemod: {add_s_0.02d: 4.13, add_s_0.05d: 27.21, add_s_0.1d: 58.05}  # (b) Occlusion-LINEMOD
