"""Hydra configs of RNNPose, importable as ``rnnpose.conf`` (``config_path="pkg://rnnpose.conf"``)."""
