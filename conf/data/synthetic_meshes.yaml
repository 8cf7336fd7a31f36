# Synthetic samples of every mesh (PLY / OBJ / GLB) of a folder, named after the file stems:
#   python -m rnnpose.train data=synthetic_meshes data.mesh_dir=/data/my_meshes data.units=mm
defaults:
  - synthetic
  - _self_

_inputs_: [mesh_dir, units, symmetric]             # wiring-only keys, not DataModule arguments
mesh_dir: ???
units: m                           # of the files' coordinates: m, cm or mm (converted to metres)
symmetric: []                      # names of the objects evaluated with ADD-S

objects:
  _target_: rnnpose.objects.load_mesh_folder
  _partial_: true
  folder: ${..mesh_dir}
  units: ${..units}
  symmetric: ${..symmetric}
  num_points: 2048
