# The quickstart's data (+experiment=quickstart): synthetic renders of one built-in object, the
# duck (data.objects.names=null: all seven), on 128 x 128 patches, 400 training samples per
# epoch, 64 held-out (validation) and 140 test samples.
defaults:
  - synthetic
  - _self_

objects:
  names: [duck]                    # one object learns fastest per CPU-minute (docs/learning_study.md)
train_size: 400
val_size: 64
test_size: 140
batch_size: 4
num_workers: 1
patch_size: 128
