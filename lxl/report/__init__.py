"""Reports: tables regenerated from MLflow runs (``lxl-report``) with their statistics (t-intervals over seeds,
paired cluster-bootstrap differences between rows: docs/statistics.md), the same numbers as JSON, and figures."""
