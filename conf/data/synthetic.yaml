# On-the-fly synthetic samples of the built-in objects (the sample keys of docs/architecture.md).
# Initial-pose noise comes from the perturb group: perturb@data.train_noise=... and
# perturb@data.eval_noise=... on the command line.
defaults:
  - /perturb@train_noise: deepim_train
  - /perturb@eval_noise: paper_robust
  - _self_

_target_: rnnpose.data_modules.synthetic_datamodule.SyntheticDataModule
objects:
  _target_: rnnpose.objects.builtin_objects
  _partial_: true
  num_points: 2048                 # a subset: +data.objects.names=[mug,can]
train_size: 10000                  # samples per training epoch (a fresh random stream)
val_size: 64                       # fixed validation set (deterministic in seed and index)
test_size: 256                     # fixed test set
batch_size: 8
num_workers: 4
seed: 0
patch_size: ${default:}            # observed patch around T_init (the paper's: geometry/crops.py)
patch_padding: ${default:}
distance: [0.5, 1.5]
rotation: uniform
background_dir: null               # optional folder of images mixed into the backgrounds
curriculum: null                   # small initial-pose errors first, e.g. {_target_: rnnpose.data_modules.synthetic.NoiseCurriculum, start: 0.3, samples: 2000}
occlusion:
  _target_: rnnpose.data_modules.synthetic.Occlusion
  prob: 0.5
  object_prob: 0.5
  max_coverage: 0.6
  min_visible: 0.3
augmentation:
  _target_: rnnpose.data_modules.augment.PhotometricAugmentation
