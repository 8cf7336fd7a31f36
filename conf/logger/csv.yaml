# Metrics in <run dir>/csv/version_*/metrics.csv; images as PNG files in <run dir>/images.
# A resumed run appends to its version's metrics.csv; every row is written when it is logged.
csv:
  _target_: rnnpose.lightning_modules.loggers.ContinuedCSVLogger
  save_dir: ${paths.output_dir}
  name: csv
  flush_logs_every_n_steps: 1
