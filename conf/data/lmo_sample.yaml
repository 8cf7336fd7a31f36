# Real Occlusion-LINEMOD frames in BOP format: the 20-frame sample in paths.data_dir (by default
# ../shared/data beside the repository; $RNNPOSE_LMO_SAMPLE names the folder itself), or any BOP
# dataset folder with data.root=...
# Initial poses from a BOP results CSV (data.init_poses=...), or, with data.init_poses=null,
# the ground truth disturbed with the eval noise (perturb@data.eval_noise=...).
defaults:
  - /perturb@eval_noise: paper_robust
  - _self_

_target_: rnnpose.data_modules.bop.BopDataModule
root: ${oc.env:RNNPOSE_LMO_SAMPLE,${paths.data_dir}/lmo_sample}
split: test
models_dir: models
eval_models_dir: models_eval
init_poses: init_poses/coarse_lmo-test.csv
num_points: 2048
batch_size: 8
num_workers: 0
patch_size: ${default:}            # observed patch around T_init (the paper's: geometry/crops.py)
patch_padding: ${default:}
