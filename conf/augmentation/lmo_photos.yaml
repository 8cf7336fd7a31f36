# The photometric augmentation fitted to the LM-O sample frames' statistics (scripts/lmo_look.py):
# darker, less saturated, more contrast, always a little sensor noise, often a slight blur.
_target_: rnnpose.data_modules.augment.PhotometricAugmentation
brightness: [0.65, 1.1]
contrast: [0.9, 1.4]
saturation: [0.45, 0.95]
hue: 0.03
jitter_prob: 0.9
blur_sigma: [0.3, 0.9]
blur_prob: 0.3
noise_std: [0.003, 0.02]
noise_prob: 0.9
