# @package _global_
# The initial pose, unchanged: the floor every refiner must beat.
refiner:
  name: identity
