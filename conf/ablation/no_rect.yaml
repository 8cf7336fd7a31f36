# @package _global_
# w/o C_t' rect.: the next iteration starts from the GRU's field, not the pose-rectified one.
model:
  field:
    rectify: false
