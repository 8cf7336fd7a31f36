# @package _global_
# w/o L_ma: no model alignment loss, so no gradient reaches the network through the LM solver.
loss:
  w_ma: 0.0
