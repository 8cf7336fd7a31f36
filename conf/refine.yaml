# python -m rnnpose.refine refiner=oracle data=lmo_sample output=refined.csv          BOP mode
# python -m rnnpose.refine refiner=learned ckpt_path=PATH data=lmo_sample output=refined.csv
# python -m rnnpose.refine refiner=learned ckpt_path=PATH image=rgb.png camera=camera.json \
#     mesh=obj.ply init=pose.json output=refined.json                                  single mode
# BOP mode refines the rows of data.init_poses (a BOP results CSV) on the images of data.root
# and writes a BOP results CSV; single mode writes the refined pose as JSON and an overlay PNG.
defaults:
  - data: lmo_sample
  - model: rnnpose        # loop, crops and solver of oracle / classical (learned: from the checkpoint)
  - refiner: learned
  - scorer: none          # scorer=edges: a refined pose is returned only if it explains the image better
  - paths: default
  - hydra: default
  - _self_

renderer:
  _target_: rnnpose.render.pyrender_backend.PyrenderRenderer

task_name: refine
seed: 0
output: null                       # BOP mode: the results CSV to write (and <stem>.failed.csv beside it: the
                                   #   rows left out, each with its reason); single mode: the pose JSON
hypotheses: best                   # BOP mode: best (highest score per image and object), all rows, or
                                   #   scored (all rows refined, the best-scoring pose kept; needs scorer=)
patch_size: null                   # the observed patch around the initial pose; null: the checkpoint's
patch_padding: null                #   (learned) or the default (geometry/crops.py: oracle, classical)
device: auto
# single mode
image: null                        # an RGB image
camera: null                       # BOP camera.json (fx, fy, cx, cy) or a scene_camera.json entry (cam_K)
mesh: null                         # the object's mesh (PLY, OBJ, GLB)
units: mm                          # of the mesh's coordinates: mm (BOP models), cm or m
init: null                         # JSON 4 x 4 in metres, a JSON {cam_R_m2c, cam_t_m2c} in mm, or a one-row BOP CSV
gt: null                           # the true pose (same formats), for refiner=oracle and the overlay's blue box
