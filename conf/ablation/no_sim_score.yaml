# @package _global_
# w/o similarity score: the LM weights every foreground pixel equally; no descriptors, no L_desc.
model:
  field:
    similarity:
      disabled: true
    descriptor_3d: null
    descriptor_2d: null
loss:
  w_desc: 0.0
