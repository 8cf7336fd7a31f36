# w/o C_t' rect.: the next iteration starts from the GRU's field, not the pose-rectified one.
no_rect:
  _target_: rnnpose.ablation.Ablation
  _recursive_: false
  implies:
    model.field.rectify: false
