# python -m rnnpose.diagnose refiner=classical data=lmo_sample       the errors after every iteration
# python -m rnnpose.diagnose refiner=learned ckpt_path=PATH data=lmo_sample
# Writes iterations.md, first_iteration.json, iterations.png, iterations_per_object.png and per_iteration.csv in the run
# directory. The data, refiner and device settings are rnnpose.evaluate's.
defaults:
  - evaluate
  - _self_

task_name: diagnose
beside: [identity, oracle]         # refined on the same samples, with the refiner's loop (crops, cycles, solver)
