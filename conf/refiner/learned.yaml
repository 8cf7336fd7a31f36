# @package _global_
# A trained RNNPose: ckpt_path=PATH (its network and patch settings are read from the checkpoint).
refiner:
  _target_: rnnpose.refiner.Refiner.from_checkpoint
  path: ${ckpt_path}
ckpt_path: ???
