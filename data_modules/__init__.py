"""DataModules, datasets, pose perturbation and augmentation of RNNPose."""
