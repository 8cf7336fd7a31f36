# Synthetic samples of every mesh (PLY / OBJ / GLB) of a folder, named after the file stems:
#   python -m rnnpose.train data=synthetic_meshes data.mesh_dir=/data/my_meshes data.mesh_scale=0.001
defaults:
  - synthetic
  - _self_

_inputs_: [mesh_dir, mesh_scale, symmetric]        # wiring-only keys, not DataModule arguments
mesh_dir: ???
mesh_scale: 1.0                    # to metres (0.001 for meshes in mm)
symmetric: []                      # names of the objects evaluated with ADD-S

objects:
  _target_: rnnpose.objects.load_mesh_folder
  _partial_: true
  folder: ${..mesh_dir}
  scale: ${..mesh_scale}
  symmetric: ${..symmetric}
  num_points: 2048
