# Runs go to <log_dir>/<task_name>/runs/<time> (multiruns: .../multiruns/<time>/<job number>).
log_dir: ${oc.env:RNNPOSE_LOG_DIR,logs}
output_dir: ${hydra:runtime.output_dir}
