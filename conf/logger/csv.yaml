# Metrics in <run dir>/csv/version_*/metrics.csv; images as PNG files in <run dir>/images.
csv:
  _target_: lightning.pytorch.loggers.CSVLogger
  save_dir: ${paths.output_dir}
  name: csv
