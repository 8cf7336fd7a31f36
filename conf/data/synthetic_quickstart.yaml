# The quickstart's data (+experiment=quickstart): synthetic renders of the built-in objects on
# 128 x 128 patches, 400 training samples per epoch, 64 held-out (validation) and 140 test samples.
defaults:
  - synthetic
  - _self_

train_size: 400
val_size: 64
test_size: 140
batch_size: 4
num_workers: 1
patch_size: 128
