# w/o similarity score: the LM weights every foreground pixel equally; no descriptors, no L_desc.
no_sim_score:
  _target_: rnnpose.ablation.Ablation
  _recursive_: false
  implies:
    model.field.similarity.disabled: true
    model.field.descriptor_3d: null
    model.field.descriptor_2d: null
    loss.w_desc: 0.0
