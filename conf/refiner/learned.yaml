# @package _global_
# A trained RNNPose: ckpt_path=PATH (its network and patch settings are read from the checkpoint).
refiner:
  name: learned
ckpt_path: ???
