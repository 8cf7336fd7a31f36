# Synthetic samples of every mesh (PLY / OBJ / GLB) of a folder, named after the file stems:
#   python -m rnnpose.train data=synthetic_meshes data.objects.folder=/data/my_meshes data.objects.units=mm
defaults:
  - synthetic
  - _self_

objects:
  _target_: rnnpose.objects.load_mesh_folder
  _partial_: true
  folder: ???
  units: m                         # of the files' coordinates: m, cm or mm (converted to metres)
  symmetric: []                    # names of the objects evaluated with ADD-S
  num_points: 2048
