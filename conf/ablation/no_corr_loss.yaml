# @package _global_
# w/o L_corr: no supervision of the correspondence fields.
loss:
  w_corr: 0.0
