# @package _global_
# Clears model.field.context_encoder so that an ablation can put a different encoder in its place
# (a dictionary merged onto the 3D encoder's would keep that encoder's keys).
model:
  field:
    context_encoder: null
