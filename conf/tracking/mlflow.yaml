# MLflow with an explicit sqlite store and artifact location under the command's output folder.
enabled: true
uri: sqlite:///${lxl.abspath:${paths.output_dir}}/mlflow.db
artifact_location: file://${lxl.abspath:${paths.output_dir}}/mlartifacts
experiment: lxl
parent_run_id: null   # set by lxl-sweep: runs of a sweep are grouped under one parent run
sweep: null           # the sweep file's stem, as a tag
skip_finished: true   # a run whose config equals a FINISHED run of the experiment is skipped
