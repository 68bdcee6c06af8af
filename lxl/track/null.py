"""The tracker that logs nothing (tracking disabled, or a DDP rank other than 0): importing it needs no mlflow,
so a run with ``tracking.enabled=false`` runs where mlflow is not installed (a GPU machine with torch alone)."""


class NullTracker:
    """The same interface, logging nothing (tracking disabled, or a non-zero DDP rank)."""

    run_id = None

    def start(self, *a, **k):
        return None

    def attach(self, *a, **k):
        return None

    def finish(self, *a, **k):
        return None

    def log_params(self, *a, **k):
        return None

    def log_metrics(self, *a, **k):
        return None

    def set_tags(self, *a, **k):
        return None

    def log_artifact(self, *a, **k):
        return None

    def log_artifacts(self, *a, **k):
        return None

    def find_finished(self, *a, **k):
        return None

    def record_reuse(self, *a, **k) -> None:
        pass

    def ensure_views(self, *a, **k) -> None:
        pass

    def find_unfinished(self, *a, **k):
        return None
