# @package _global_
# The initial pose, unchanged: the floor every refiner must beat.
refiner:
  _target_: rnnpose.refiner.Refiner.identity
