# MLflow with an explicit sqlite store and artifact location under the command's output folder.
defaults:
  - tracking_schema
  - _self_
enabled: true
# One store for every command by default (single runs, sweeps, lxl-eval), so that they compare in one MLflow UI:
# $LXL_TRACKING_URI if set (e.g. http://127.0.0.1:5000 of a running `mlflow server`), else <paths.root>/mlflow.db.
uri: ${lxl.tracking_uri:${paths.root}}
artifact_location: file://${lxl.abspath:${paths.root}}/mlartifacts
experiment: lxl
parent_run_id: null   # set by lxl-sweep: runs of a sweep are grouped under one parent run
sweep: null           # the sweep file's stem, as a tag
skip_finished: true   # a run whose config equals a FINISHED run of the experiment is skipped
