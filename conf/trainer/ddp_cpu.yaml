# DDP on the CPU with the gloo backend: 2 processes (for tests and laptops).
defaults:
  - default

accelerator: cpu
devices: 2
strategy:
  _target_: lightning.pytorch.strategies.DDPStrategy
  process_group_backend: gloo
use_distributed_sampler: true
