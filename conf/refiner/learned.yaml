# A trained RNNPose: ckpt_path=PATH (its network config is read from the checkpoint).
name: learned
