"""onnxruntime against torch eager on the part of the detector the ONNX graph covers (``lxl-bench --onnx``).

What is timed, in one process, on one synthetic frame of the preset's real shapes (1024 radar points, as the
``model`` section), fp32, CPU:

* **torch eager**: :func:`lxl.deploy.onnx.torch_task_outputs` — the radar pillarisation, the pillar feature net
  through the head's convolutions, with the model's own (``fast``) lift — under ``torch.inference_mode``, in
  ``channels_last`` when the ``model`` section uses it.
* **onnxruntime**: :meth:`lxl.deploy.onnx.OnnxDetector.raw` — the same torch pillarisation (outside the graph),
  then the exported graph (pillar feature net through the head's convolutions, ``literal`` lift, the calibration an
  input) in onnxruntime's ``CPUExecutionProvider``.

Both therefore include the pillarisation and neither the head's decoding and NMS (the same torch code after
either). Threads: torch's intra-op threads (``torch.get_num_threads()``) and onnxruntime's
``intra_op_num_threads`` are the same number (inter-op: 1); torch also runs the pillarisation inside the
onnxruntime timing. The two are timed one after the other, never interleaved (all torch runs, then all
onnxruntime runs), each as median (min, max) of ``runs`` after ``warmup`` untimed calls (torch's first builds the
lift's look-up table; onnxruntime's first allocates its arena); the first call of each is also reported.

Also recorded: the export time (:func:`lxl.deploy.onnx.export`, the trace and the write), the session creation
time (onnxruntime's graph optimisation), the file size, the pillarisation alone, and parity on that frame: the
largest relative error of the head maps (onnxruntime vs ``torch_task_outputs``,
:func:`lxl.deploy.onnx.max_relative_error`) and whether the detections after decoding and NMS are the same (same
count, same labels, boxes and scores within :data:`BOX_TOL` / :data:`SCORE_TOL`, matched one to one per label:
detections of equal score may leave NMS in either order, :func:`match_detections`).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import torch

from lxl.bench.common import RADAR_POINTS_PER_FRAME, time_fn
from lxl.bench.model import to_channels_last
from lxl.deploy.onnx import BOX_TOL, SCORE_TOL, match_detections, same_detections  # noqa: F401 (re-exported)


def bench_onnx(overrides: list[str], warmup: int, runs: int, channels_last: bool = True) -> dict:
    """Export one model, then time torch eager vs onnxruntime on the graph's scope and check their parity (see the
    module docstring; run it in a fresh subprocess, which sets the threads).

    Args:
        overrides: the model's config overrides (preset + variant).
        warmup: untimed calls of each before its timed ones (at least 1).
        runs: timed calls of each.
        channels_last: run the torch model with its 2-D conv weights in ``torch.channels_last`` (exported before
            the conversion; ONNX has no memory format).
    """
    import onnxruntime as ort

    from lxl.api import build_model, compose
    from lxl.deploy.onnx import (
        OPSET,
        TASK_FIELDS,
        OnnxDetector,
        export,
        graph_inputs,
        max_relative_error,
        torch_task_outputs,
    )
    from lxl.testing import make_batch

    torch.manual_seed(0)
    cpu = torch.device("cpu")
    threads = torch.get_num_threads()
    cfg = compose(overrides)
    model = build_model(cfg).eval()
    batch = make_batch(cfg, batch_size=1, seed=0, num_points=RADAR_POINTS_PER_FRAME)
    vt = model.camera.view_transform if model.camera is not None else None
    result: dict = {
        "params_m": round(sum(p.numel() for p in model.parameters()) / 1e6, 2), "threads": threads,
        "torch_threads": threads, "ort_intra_op_threads": threads, "ort_inter_op_threads": 1,
        "warmup": warmup, "runs": runs, "channels_last": channels_last, "opset": OPSET,
        "onnxruntime_version": ort.__version__, "torch_lift_impl": getattr(vt, "impl", None) if vt else None,
        "onnx_lift_impl": "literal" if vt is not None else None,
        "image_shape": list(batch.images.shape[-2:]) if model.camera is not None else None,
    }
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "model.onnx"
        t0 = time.perf_counter()
        export(model, batch, path)
        result["export_s"] = round(time.perf_counter() - t0, 2)
        result["file_mb"] = round(path.stat().st_size / 1e6, 2)
        if channels_last:
            to_channels_last(model)
        t0 = time.perf_counter()
        det = OnnxDetector(path, model, threads=threads)
        result["session_init_s"] = round(time.perf_counter() - t0, 2)
        result["graph_optimization_level"] = str(ort.SessionOptions().graph_optimization_level)

        def torch_fn():
            with torch.inference_mode():
                return torch_task_outputs(model, batch)

        def first(fn):
            t0 = time.perf_counter()
            fn()
            return round((time.perf_counter() - t0) * 1e3, 2)

        def pillarise():
            with torch.inference_mode():
                graph_inputs(model, batch)

        result["torch_first_call_ms"] = first(torch_fn)
        result["torch_eager"] = time_fn(torch_fn, runs, warmup - 1, cpu).as_dict()
        result["pillarisation"] = time_fn(pillarise, runs, 1, cpu).as_dict()

        def ort_fn():
            return det.raw(batch)

        result["ort_first_call_ms"] = first(ort_fn)
        result["onnxruntime"] = time_fn(ort_fn, runs, warmup - 1, cpu).as_dict()
        ort_ms, torch_ms = result["onnxruntime"]["median_ms"], result["torch_eager"]["median_ms"]
        result["ratio_ort_over_torch"] = round(ort_ms / torch_ms, 3)
        got, ref = det.task_outputs(batch), torch_fn()
        result["max_rel_err"] = max_relative_error([getattr(o, f) for o in got for f in TASK_FIELDS],
                                                   [getattr(o, f) for o in ref for f in TASK_FIELDS])
        with torch.no_grad():
            result.update(same_detections(model.head.predict(got)[0], model.head.predict(ref)[0]))
    for k in ("torch_eager", "onnxruntime", "pillarisation"):
        result[k] = {n: round(v, 2) if isinstance(v, float) else v for n, v in result[k].items()}
    return result
