"""Reports: tables regenerated from MLflow runs (``lxl-report``) and figures."""
