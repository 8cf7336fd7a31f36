# The recurrent field estimator of the paper: RAFT basic encoder 64-96-128 -> 256 at 1/8,
# all-pairs correlation with 4 levels and radius 4, separable ConvGRU with hidden 128, a KPConv
# 3D context of 256 channels (128 hidden + 128 input), 32-d 3D and 2D descriptors.
_target_: rnnpose.models.recurrent_field.RecurrentField
context_mode: 3d
corr_levels: 4
corr_radius: 4
rectify: true
coarse_reset: ${default:}          # resized (the public code's: the rectified field at full resolution, zero off the object, resized to 1/8) or cells (before)
mixed_precision: auto              # bfloat16 CNNs and GRU where that is fast (GPUs; CPUs with AMX / AVX512-BF16)
image_encoder:
  _target_: rnnpose.models.encoder.BasicEncoder
  channels: [64, 96, 128]
  output_dim: 256
  norm: instance
update_block:
  _target_: rnnpose.models.update.UpdateBlock
  corr_channels: ${corr_channels:${..corr_levels},${..corr_radius}}
  hidden_dim: 128
  context_dim: 128
context_encoder:
  _target_: rnnpose.models.context3d.Context3DEncoder
  out_dim: ${sum:${..update_block.hidden_dim},${..update_block.context_dim}}
  scale: 0.1
  widths: [128, 256, 512, 1024]
  subsampling: prefix  # object points come in farthest-point order
descriptor_3d:
  _target_: rnnpose.models.descriptors.Descriptor3D
  out_dim: 32
  widths: [128, 256, 512, 1024]
  subsampling: prefix
descriptor_2d:
  _target_: rnnpose.models.descriptors.Descriptor2D
  out_dim: 32
  widths: [64, 64, 128, 128]
  decoder_width: 128
  head_width: 256
similarity:
  _target_: rnnpose.models.descriptors.SimilarityScore
  init_sigma: 1.0
  disabled: false
