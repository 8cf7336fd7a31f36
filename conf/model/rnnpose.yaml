# The paper's network (Sec. 4.1 and its public code): the refinement loop with 3 cycles x 4
# iterations on 240 x 240 zoom-in crops and the LM on every pixel, around the recurrent field
# estimator (model/field/recurrent.yaml).
defaults:
  - field: recurrent
  - _self_

_target_: rnnpose.models.loop.RefinementLoop
num_cycles: 3
num_iterations: 4
crop_size: 240
crop_padding: 0.15
lm_steps: 2
lm_damping: 100.0
solver_stride: 1
gradient_mode: per_iteration      # each LM starts from the previous estimate, detached (the paper's code)
eval_cycles: null                  # K and N when refining (evaluation mode); null: as in training
eval_iterations: null
