"""LightningModules and callbacks of RNNPose."""
