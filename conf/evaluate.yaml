# python -m rnnpose.evaluate refiner=learned ckpt_path=PATH     a trained network
# python -m rnnpose.evaluate refiner=identity                   the initial poses
# python -m rnnpose.evaluate refiner=oracle                     ground-truth field + the LM solver
# python -m rnnpose.evaluate refiner=classical                  OpenCV DIS flow + the LM solver
# python -m rnnpose.evaluate data=lmo_sample results=PATH      a BOP results CSV, scored as it is
# Prints the per-object table; writes metrics.json, per_instance.csv and overlays/ in the run directory.
defaults:
  - data: synthetic
  - model: rnnpose        # loop, crops and solver of oracle / classical (learned: from the checkpoint)
  - refiner: learned
  - scorer: none          # scorer=edges: a refined pose is returned only if it explains the image better
  - paths: default
  - hydra: default
  - _self_

renderer:
  _target_: rnnpose.render.pyrender_backend.PyrenderRenderer

task_name: evaluate
seed: 0
results: null                      # a BOP results CSV to score as it is (absolute or relative to data.root)
split: test                        # test or val split of the DataModule
num_figures: 8                     # overlays/<object>.png: the first instance of up to this many objects
device: auto
optimized_metric: add_s_0.1d
