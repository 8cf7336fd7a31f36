# w/o L_corr: no supervision of the correspondence fields.
no_corr_loss:
  _target_: rnnpose.ablation.Ablation
  _recursive_: false
  implies:
    loss.w_corr: 0.0
