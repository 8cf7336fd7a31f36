# Runs go to <log_dir>/<task_name>/runs/<time> (multiruns: .../multiruns/<time>/<job number>).
root_dir: ${project_root:}                                      # the repository (else the working directory)
data_dir: ${oc.env:RNNPOSE_DATA_DIR,${paths.root_dir}/../shared/data}   # datasets, e.g. lmo_sample/
log_dir: ${oc.env:RNNPOSE_LOG_DIR,logs}
output_dir: ${hydra:runtime.output_dir}
