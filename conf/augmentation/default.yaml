# The photometric augmentation of the training patches (data.augmentation): colour jitter, blur, noise.
_target_: rnnpose.data_modules.augment.PhotometricAugmentation
