# The synthetic Occlusion-LINEMOD test set, where real coarse poses are: plain renders of the 8
# LM-O models (found as data=lmo_sample finds them), initial poses at the real coarse estimator's
# errors (lmo_coarse, whatever perturb@data.eval_noise says), 128 samples of the test split of the
# training generator of +experiment=lmo_synthetic (not its held-out val split, which chooses
# best.ckpt), deterministic in data.seed. It scores any weights, and the baselines:
#   python -m rnnpose.evaluate refiner=learned ckpt_path=W data=lmo_heldout
#   python -m rnnpose.evaluate refiner=identity data=lmo_heldout      (or oracle, classical)
defaults:
  - synthetic_bop
  - /perturb@test_noise: lmo_coarse
  - _self_

objects:
  models_dir: ${oc.env:RNNPOSE_LMO_SAMPLE,${paths.data_dir}/lmo_sample}/models
  eval_models_dir: ${oc.env:RNNPOSE_LMO_SAMPLE,${paths.data_dir}/lmo_sample}/models_eval
test_size: 128
batch_size: 4
num_workers: 1
patch_size: 128                    # the LM-O recipe's (a checkpoint's own patch settings win in rnnpose.evaluate)
