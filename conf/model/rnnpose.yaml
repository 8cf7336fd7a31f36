# The paper's network (Sec. 4.1 and its public code): the refinement loop around the recurrent
# field estimator (model/field/recurrent.yaml). The loop's settings are RefinementLoop's defaults
# (models/loop.py: the paper's cycles, iterations, crops and solver), read by ${default:}.
defaults:
  - field: recurrent
  - _self_

_target_: rnnpose.models.loop.RefinementLoop
num_cycles: ${default:}           # K rendering cycles
num_iterations: ${default:}       # N recurrent iterations per cycle
crop_size: ${default:}            # the zoom-in crop's side (pixels) and padding
crop_padding: ${default:}
lm_steps: ${default:}             # LM steps per iteration and their damping
lm_damping: ${default:}
solver_stride: ${default:}        # the LM on every s-th pixel
gradient_mode: ${default:}        # per_iteration: each LM starts from the previous estimate, detached
eval_cycles: ${default:}          # K and N when refining (evaluation mode); null: as in training
eval_iterations: ${default:}
