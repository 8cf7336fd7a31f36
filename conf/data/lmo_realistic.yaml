# Synthetic samples of a BOP models folder that look like the Occlusion-LINEMOD photographs:
#   python -m rnnpose.train +experiment=lmo_synthetic data=lmo_realistic
# Needs scikit-image and scikit-learn (their photographs) and fast-simplification (clutter meshes):
#   pip install -e ".[realistic]"
# Everything but the augmentation also shapes the held-out and test sets (deterministic in seed
# and index), so that synthetic held-out numbers speak of photograph-like inputs.
# Each part below is switched off by the one override named beside it (today's samples, the
# `synthetic_bop` config, are all of them switched off), so that an A/B comparison changes one
# thing. The numbers were set from the 20 LM-O sample frames' ground truth and image statistics
# (scripts/lmo_look.py prints both sets of statistics and draws docs/lmo_synthetic_vs_real.png);
# nothing trains on those frames.
defaults:
  - synthetic_bop
  - /augmentation@augmentation: lmo_photos   # Off: augmentation@data.augmentation=default (today's)
  - _self_

# Viewpoints and distances of a camera above a table. Off: data.distance=[0.5,1.5] and data.rotation=uniform
distance: [0.6, 1.3]               # the sample's ground-truth depths: 5-95 % 0.67-1.26 m
rotation:                          # camera elevation 5-80 deg (sample: 10-73, median 38), model z up +-45 deg
  _target_: rnnpose.data_modules.gt_poses.TabletopViews
  elevation_deg: [5.0, 80.0]
  roll_deg: 45.0

# Backgrounds: packaged photographs (random crops, zooms, flips, colour shifts) and marker boards
# beside the procedural kinds. Off: data.backgrounds=null (photographs alone off: data.backgrounds.photos=false)
backgrounds:
  _target_: rnnpose.data_modules.backgrounds.BackgroundSampler
  kinds: [noise, gradient, shapes, texture, markers, markers]   # a kind listed twice is drawn twice as often
  photos: true
  image_prob: 0.7                  # probability of a photograph
  zoom: [1.5, 6.0]                 # a patch sees a 1/1.5 to 1/6 wide part of a photograph
  flip: true
  colour_shift: 0.25

# The other objects of the registry standing around the target on its support plane, in front of
# and behind it, merged by depth (mask_gt / depth_gt: the target's visible part). Off: data.clutter=null
clutter:
  _target_: rnnpose.data_modules.clutter.Clutter
  count: [3, 6]
  reach: 0.5                       # gaps up to half a target diameter: LM-O's objects stand close
  max_coverage: 0.6                # a clutter object hiding more of the target is left out
  max_faces: 4000                  # clutter rendered from meshes simplified to 4000 faces (the target: as it is)

# Lights: up to three directional and two point lights of random intensity (0 switches a light
# off) and colour temperature, shared by all objects of a sample. Off: data.lighting=null
lighting:
  _target_: rnnpose.render.base.Lighting
  ambient: [0.3, 0.8]
  camera_light: [0.2, 1.2]
  num_directional: 3
  directional_intensity: [0.0, 1.2]
  num_point: 2
  point_intensity: [0.0, 1.0]
  colour_temperature: [4500.0, 6800.0]

# Materials: brightness, gamma and saturation of each object's scanned colours. Off: data.surface=null
surface:
  _target_: rnnpose.data_modules.appearance.SurfaceJitter
  brightness: [0.8, 1.25]
  gamma: [0.85, 1.15]
  saturation: [0.8, 1.2]
