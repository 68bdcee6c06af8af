"""MLflow tracking — the only module of lxl that imports mlflow.

Everything goes through an explicit :class:`mlflow.tracking.MlflowClient` on an explicit sqlite store and an
explicit artifact location (no global ``mlflow.start_run`` state, no silent ``./mlruns``). Metrics and params
are logged in batches (one ``log_batch`` call costs about as much as one ``log_metric``).
"""

from __future__ import annotations

import contextlib
import fcntl
import logging
import time
import traceback
from collections.abc import Mapping
from pathlib import Path

from mlflow.entities import Metric, Param, RunTag
from mlflow.exceptions import MlflowException
from mlflow.tracking import MlflowClient

from lxl.track import ui
from lxl.track.null import NullTracker  # noqa: F401  (re-exported: the tracker interface lives beside it)

log = logging.getLogger(__name__)
# MLflow announces its sqlite migrations at INFO on stderr ("Creating initial MLflow database tables..."): keep
# stderr for what the user must read.
for _name in ("mlflow.store.db.utils", "alembic.runtime.migration"):
    logging.getLogger(_name).setLevel(logging.WARNING)

MAX_PARAM_LEN = 6000
BATCH = 100  # mlflow's limit of params per log_batch call
# The tag of a sweep parent run that names a cell reused from a FINISHED run of an identical configuration trained
# into another folder: ``reused/<job folder name>`` = that run's id.
REUSED_TAG = "reused/"


@contextlib.contextmanager
def _store_lock(uri: str):
    """An exclusive file lock beside a sqlite store (``<db>.lock``), held while the store is created: the first
    process runs MLflow's migrations and creates the experiment, the others wait and then find both. Works
    across any launcher's processes (joblib, submitit, torchrun) on one machine or a shared POSIX disk."""
    if not uri.startswith("sqlite:///"):
        yield
        return
    db = Path(uri[len("sqlite:///"):])
    db.parent.mkdir(parents=True, exist_ok=True)
    with open(db.with_name(db.name + ".lock"), "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def ensure_store(uri: str, experiment: str, artifact_location: str) -> str:
    """Create the sqlite DB (migrations run once) and the experiment if needed; returns the experiment id.

    Safe when many jobs start at once: creation happens under a file lock (two processes migrating one fresh
    sqlite DB at once make alembic fail in one of them).
    """
    with _store_lock(uri):
        client = MlflowClient(tracking_uri=uri)
        exp = client.get_experiment_by_name(experiment)
        if exp is not None:
            return exp.experiment_id
        try:
            return client.create_experiment(experiment, artifact_location=artifact_location,
                                            tags={ui.EXPERIMENT_KIND_TAG: ui.MODEL_TRAINING})
        except MlflowException:  # created concurrently by a process on another machine (no shared lock)
            return client.get_experiment_by_name(experiment).experiment_id


class Tracker:
    """One MLflow run.

    Args:
        uri: tracking URI (``sqlite:///...``). experiment: name. artifact_location: for a new experiment.
    """

    def __init__(self, uri: str, experiment: str, artifact_location: str) -> None:
        self.uri = uri
        self.experiment_id = ensure_store(uri, experiment, artifact_location)  # first: creates the store
        self.client = MlflowClient(tracking_uri=uri)
        self.run_id: str | None = None

    # --- runs ---------------------------------------------------------------------------------------------
    def start(self, run_name: str, tags: Mapping[str, str] | None = None, parent_run_id: str | None = None) -> str:
        t = {"mlflow.runName": run_name, **{k: str(v) for k, v in (tags or {}).items()}}
        if parent_run_id:
            t["mlflow.parentRunId"] = parent_run_id
        run = self.client.create_run(self.experiment_id, tags=t, run_name=run_name)
        self.run_id = run.info.run_id
        return self.run_id

    def attach(self, run_id: str) -> None:
        """Continue logging into an existing run (resumed training)."""
        self.run_id = run_id
        self.client.update_run(run_id, status="RUNNING")

    def finish(self, status: str = "FINISHED", error: BaseException | None = None) -> None:
        if self.run_id is None:
            return
        if error is not None:
            text = "".join(traceback.format_exception(type(error), error, error.__traceback__))
            self.set_tags({"error": f"{type(error).__name__}: {error}"[:5000], "error_traceback": text[-5000:]})
        self.client.set_terminated(self.run_id, status=status)

    def ui_hint(self) -> str:
        """Where to compare this run in the MLflow UI: how to serve a sqlite store, and the links of lxl's two views
        of the experiment's runs table (:mod:`lxl.track.ui`), one per line."""
        return "\n".join(ui.ui_hint(self.uri, self.experiment_id))

    def ensure_views(self, protocol: str | None, expand=()) -> None:
        """The experiment's model-training kind and lxl's two runs-table views (:func:`lxl.track.ui.ensure_views`);
        a UI problem never stops a run."""
        try:
            ui.ensure_views(self.client, self.experiment_id, protocol, expand)
        except MlflowException as e:
            log.warning("could not set the MLflow UI views of experiment %s: %s", self.experiment_id, e)

    # --- logging --------------------------------------------------------------------------------------------
    def log_params(self, params: Mapping[str, object]) -> None:
        items = [Param(k[:250], str(v)[:MAX_PARAM_LEN]) for k, v in params.items()]
        for i in range(0, len(items), BATCH):
            self.client.log_batch(self.run_id, params=items[i:i + BATCH])

    def log_metrics(self, metrics: Mapping[str, float], step: int = 0) -> None:
        ts = int(time.time() * 1000)
        items = [Metric(k, float(v), ts, int(step)) for k, v in metrics.items() if v is not None and v == v]
        for i in range(0, len(items), 1000):
            self.client.log_batch(self.run_id, metrics=items[i:i + 1000])

    def set_tags(self, tags: Mapping[str, object]) -> None:
        items = [RunTag(k, str(v)[:5000]) for k, v in tags.items()]
        for i in range(0, len(items), BATCH):
            self.client.log_batch(self.run_id, tags=items[i:i + BATCH])

    def log_artifact(self, path: str | Path, artifact_path: str | None = None) -> None:
        self.client.log_artifact(self.run_id, str(path), artifact_path)

    def log_artifacts(self, folder: str | Path, artifact_path: str | None = None) -> None:
        self.client.log_artifacts(self.run_id, str(folder), artifact_path)

    def record_reuse(self, parent_run_id: str, job: str, run_id: str) -> None:
        """Tag a sweep's parent run with ``reused/<job>`` = ``run_id``: the sweep's cell ``job`` is the FINISHED run
        ``run_id`` of an identical configuration, trained in another folder (see
        :func:`lxl.harness.sweep_file.runs_of_sweep`)."""
        self.client.set_tag(parent_run_id, f"{REUSED_TAG}{job}", run_id)

    # --- queries ----------------------------------------------------------------------------------------------
    def find_finished(self, config_hash: str) -> str | None:
        """The id of a FINISHED run of this experiment with this config hash, if any."""
        runs = self.client.search_runs(
            [self.experiment_id],
            filter_string=f"tags.config_hash = '{config_hash}' and attributes.status = 'FINISHED'", max_results=1)
        return runs[0].info.run_id if runs else None

    def find_unfinished(self, config_hash: str) -> str | None:
        """The most recent non-FINISHED run with this config hash (to continue it when resuming)."""
        runs = self.client.search_runs(
            [self.experiment_id], filter_string=f"tags.config_hash = '{config_hash}'",
            order_by=["attributes.start_time DESC"], max_results=5)
        for r in runs:
            if r.info.status != "FINISHED":
                return r.info.run_id
        return None


def metric_history(uri: str):
    """A reader of metric histories of the store at ``uri``: ``(run id, key) -> [(step, value, timestamp)]``."""
    client = MlflowClient(tracking_uri=uri)
    return lambda run_id, key: [(m.step, m.value, m.timestamp) for m in client.get_metric_history(run_id, key)]


def runs_of_experiment(uri: str, experiment: str, filter_string: str = "") -> list:
    """All runs (mlflow ``Run`` objects) of an experiment, for reports."""
    client = MlflowClient(tracking_uri=uri)
    exp = client.get_experiment_by_name(experiment)
    if exp is None:
        return []
    out, token = [], None
    while True:
        page = client.search_runs([exp.experiment_id], filter_string=filter_string, max_results=1000,
                                  page_token=token)
        out.extend(page)
        token = page.token
        if not token:
            return out


def create_parent_run(uri: str, experiment: str, artifact_location: str, name: str, tags: Mapping[str, str],
                      key: str | None = None) -> str:
    """A parent run for a sweep, named ``name`` and identified by the ``sweep_parent`` tag ``key`` (default: the
    name); an existing one with that key is reused."""
    key = key or name
    t = Tracker(uri, experiment, artifact_location)
    runs = t.client.search_runs([t.experiment_id], filter_string=f"tags.sweep_parent = '{key}'",
                                order_by=["attributes.start_time DESC"], max_results=1)
    if runs:
        t.attach(runs[0].info.run_id)
        return runs[0].info.run_id
    return t.start(name, tags={"sweep_parent": key, **tags})


def runs_by_id(uri: str, run_ids) -> list:
    """The runs of these ids that the store still holds (a deleted one is left out)."""
    from mlflow.exceptions import MlflowException

    client, out = MlflowClient(tracking_uri=uri), []
    for rid in run_ids:
        try:
            out.append(client.get_run(rid))
        except MlflowException:
            continue
    return out


def ensure_experiment_views(uri: str, experiment: str, protocol: str | None, expand=()) -> list[str]:
    """:func:`lxl.track.ui.ensure_views` on the experiment named ``experiment``; returns the UI lines of
    :func:`lxl.track.ui.ui_hint` (the server command and both views' links)."""
    client = MlflowClient(tracking_uri=uri)
    exp = client.get_experiment_by_name(experiment)
    if exp is None:
        return []
    try:
        ui.ensure_views(client, exp.experiment_id, protocol, expand)
    except MlflowException as e:
        log.warning("could not set the MLflow UI views of experiment %s: %s", experiment, e)
    return ui.ui_hint(uri, exp.experiment_id)


def set_run_tags(uri: str, run_id: str, tags: Mapping[str, object]) -> None:
    client = MlflowClient(tracking_uri=uri)
    for k, v in tags.items():
        client.set_tag(run_id, k, str(v)[:5000])


def log_to_run(uri: str, run_id: str, metrics: Mapping[str, float] | None = None,
               tags: Mapping[str, object] | None = None, files=(), artifact_path: str | None = None) -> None:
    """Log into an existing run (a sweep's parent): metrics at the step after the last one logged (so that a
    regenerated report adds a point instead of a duplicate), tags, and files (replacing those of the same name)."""
    client = MlflowClient(tracking_uri=uri)
    metrics, tags, step = metrics or {}, tags or {}, 0
    if metrics:
        history = client.get_metric_history(run_id, next(iter(metrics)))
        step = 1 + max((m.step for m in history), default=-1)
    ts = int(time.time() * 1000)
    items = [Metric(k, float(v), ts, step) for k, v in metrics.items() if v == v]
    for i in range(0, len(items), 1000):
        client.log_batch(run_id, metrics=items[i:i + 1000])
    tag_items = [RunTag(k, str(v)[:5000]) for k, v in tags.items()]
    for i in range(0, len(tag_items), BATCH):
        client.log_batch(run_id, tags=tag_items[i:i + BATCH])
    for f in files:
        client.log_artifact(run_id, str(f), artifact_path)


def finish_run(uri: str, run_id: str, status: str = "FINISHED") -> None:
    MlflowClient(tracking_uri=uri).set_terminated(run_id, status=status)
