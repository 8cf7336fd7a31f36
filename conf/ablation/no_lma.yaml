# w/o L_ma: no model alignment loss, so no gradient reaches the network through the LM solver.
no_lma:
  _target_: rnnpose.ablation.Ablation
  _recursive_: false
  implies:
    loss.w_ma: 0.0
