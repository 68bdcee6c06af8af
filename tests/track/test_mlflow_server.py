"""A real ``mlflow server`` on loopback: a smoke training logs to it over HTTP; the run is read back via REST."""

import json
import os
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

BIN = Path(sys.executable).parent


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _post(url, body):
    req = urllib.request.Request(url, data=json.dumps(body).encode(), headers={"Content-Type": "application/json"})
    with urllib.request.urlopen(req, timeout=10) as r:
        return json.loads(r.read())


@pytest.mark.slow
def test_training_against_a_real_mlflow_server(tmp_path, smoke_data, lxl_env):
    port = _free_port()
    env = dict(lxl_env, MLFLOW_SERVER_ENABLE_JOB_EXECUTION="false")
    server = subprocess.Popen(
        [str(BIN / "mlflow"), "server", "--backend-store-uri", f"sqlite:///{tmp_path}/server.db",
         "--default-artifact-root", f"file://{tmp_path}/server_artifacts", "--host", "127.0.0.1", "--port", str(port),
         "--workers", "1"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.time() + 120
        while True:
            try:
                with urllib.request.urlopen(f"{base}/health", timeout=2) as r:
                    if r.status == 200:
                        break
            except OSError:
                pass
            if server.poll() is not None or time.time() > deadline:
                pytest.fail(f"mlflow server did not start: {server.stderr.read().decode()[-2000:]}")
            time.sleep(0.5)
        out = tmp_path / "run"
        p = subprocess.run(
            [sys.executable, "-m", "lxl.harness.train", "experiment=smoke", f"paths.output_dir={out}",
             f"paths.root={tmp_path}",
             f"paths.data_dir={smoke_data}", f"tracking.uri={base}", "tracking.experiment=served",
             "trainer.max_steps=3"], env=lxl_env, capture_output=True, text=True, timeout=600)
        assert p.returncode == 0, p.stderr[-3000:]
        exp = _post(f"{base}/api/2.0/mlflow/experiments/search", {"max_results": 10})
        exp_id = next(e["experiment_id"] for e in exp["experiments"] if e["name"] == "served")
        runs = _post(f"{base}/api/2.0/mlflow/runs/search", {"experiment_ids": [exp_id]})["runs"]
        assert len(runs) == 1 and runs[0]["info"]["status"] == "FINISHED"
        metrics = {m["key"]: m["value"] for m in runs[0]["data"]["metrics"]}
        params = {m["key"]: m["value"] for m in runs[0]["data"]["params"]}
        assert "final/entire_area/mAP_3d" in metrics and "final/roi/Car_3d" in metrics
        assert params["view_transform"] == "lxl_occupancy"
        assert not (out / "mlflow.db").exists()  # nothing was written to a local store
    finally:
        server.terminate()
        try:
            server.wait(timeout=20)
        except subprocess.TimeoutExpired:
            server.kill()
    assert os.path.exists(tmp_path / "server.db")
