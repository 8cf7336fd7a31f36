# Synthetic samples of the objects of a BOP models folder (models_info.json, meshes in mm: the
# BOP format fixes the units, so unlike synthetic_meshes this config has no `units` key):
#   python -m rnnpose.train data=synthetic_bop data.objects.models_dir=/data/lmo/models \
#       data.objects.eval_models_dir=/data/lmo/models_eval
defaults:
  - synthetic
  - _self_

objects:
  _target_: rnnpose.objects.load_bop_models
  _partial_: true
  models_dir: ???
  eval_models_dir: null            # e.g. models_eval/: evaluation points from these meshes
  obj_ids: null                    # all objects of models_info.json, or a list of ids
  num_points: 2048
