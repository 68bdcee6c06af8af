"""Training on CUDA: bf16 and fp16 autocast (fp16 with a gradient scaler) train with finite losses, the DDP path
runs on NCCL through torchrun, a run killed and resumed equals the uninterrupted one (bit for bit, or within a
stated tolerance where an op has no deterministic CUDA implementation, named), and the feature cache computed on the
GPU holds the CPU's features. The runs track nothing (``tracking.enabled=false``): MLflow is checked on the CPU, and
a GPU machine with torch alone need not have it."""

import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from lxl.api import compose
from lxl.build import build_model
from lxl.harness import checkpoint as ckpt
from lxl.harness.feature_cache import FeatureCache, neck_outputs
from lxl.harness.pretrain import state_dict_of
from lxl.testing import kill_at_step, make_batch

pytestmark = pytest.mark.gpu
PY = sys.executable
# torch's warn-only text: "<op> does not have a deterministic implementation, but you set ..." (op names may hold
# spaces, e.g. "median CUDA with indices output")
NONDET = re.compile(r"UserWarning: (.+?) does not have a deterministic implementation")


def _args(out, data, device, *extra):
    return ["experiment=smoke", f"paths.root={out}", f"paths.output_dir={out}", f"paths.data_dir={data}",
            f"trainer.device={device}", "trainer.visualise_frames=0", "tracking.enabled=false", *extra]


def _train(args, env, torchrun=False):
    cmd = ([PY, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=1"] if torchrun else [PY])
    p = subprocess.run([*cmd, "-m", "lxl.harness.train", *args], env=env, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, f"lxl-train failed ({p.returncode}):\n{p.stdout[-3000:]}\n{p.stderr[-5000:]}"
    return p



@pytest.mark.parametrize("precision", ["bf16", "fp16"])
def test_autocast_trains_20_steps_with_finite_losses(precision, device, tmp_path, smoke_data, lxl_env):
    if device == "cpu" and precision == "fp16":
        pytest.skip("fp16 autocast is a CUDA precision")
    out = tmp_path / precision
    p = _train(_args(out, smoke_data, device, f"trainer.precision={precision}", "trainer.epochs=4",
                     "trainer.max_steps=20", "trainer.log_every=1"), lxl_env)
    c = ckpt.load(out / "checkpoints" / "last.pt")
    assert c["global_step"] == 20
    logged = [float(x) for x in re.findall(r"loss/loss=([-+0-9.eEinfa]+)", p.stdout + p.stderr +
                                           (out / "train.log").read_text())]
    assert logged and all(math.isfinite(x) for x in logged), logged
    assert all(torch.isfinite(v).all() for v in c["model"].values() if torch.is_floating_point(v))
    if precision == "fp16":  # the scaler ran and its state is in the checkpoint (a resumed run keeps its scale)
        scale = c["grad_scaler"]["scale"]
        assert math.isfinite(float(scale)) and float(scale) > 0


def test_ddp_runs_on_nccl_through_torchrun(device, tmp_path, smoke_data, lxl_env):
    out = tmp_path / "ddp"
    p = _train(_args(out, smoke_data, device, "trainer.max_steps=3"), lxl_env, torchrun=True)
    backend = "nccl" if device == "cuda" else "gloo"
    assert f"torchrun: process group {backend}, world size 1" in p.stdout + p.stderr + (out / "train.log").read_text()
    assert ckpt.load(out / "checkpoints" / "last.pt")["global_step"] == 3
    assert (out / "final_metrics.json").is_file()


def test_resume_after_sigkill_equals_the_uninterrupted_run(device, tmp_path, smoke_data, lxl_env):
    env = dict(lxl_env, PYTHONWARNINGS="default")
    det = "trainer.deterministic=true"
    ref_out, out = tmp_path / "straight", tmp_path / "killed"
    p = _train(_args(ref_out, smoke_data, device, det), env)
    args = _args(out, smoke_data, device, det)
    log_file = tmp_path / "killed.log"
    with open(log_file, "w") as f:
        proc = subprocess.Popen([PY, "-m", "lxl.harness.train", *args], env=env, stdout=f, stderr=subprocess.STDOUT)
        step = kill_at_step(proc, out / "checkpoints" / "last.pt", 5)
    assert 5 <= step < 10
    q = _train([*args, "resume=true"], env)
    logs = p.stdout + p.stderr + log_file.read_text() + q.stdout + q.stderr
    ops = sorted(set(NONDET.findall(logs)))
    report = os.environ.get("LXL_GPU_CHECK_OUT")
    if report:  # make gpu-check lists them in its report
        Path(report, "nondeterministic_ops.json").write_text(json.dumps({"device": device, "ops": ops}))
    ref = ckpt.load(ref_out / "checkpoints" / "last.pt")["model"]
    got = ckpt.load(out / "checkpoints" / "last.pt")["model"]
    keys = [k for k, v in ref.items() if torch.is_floating_point(v)]
    exact = all(torch.equal(got[k], ref[k]) for k in keys)
    # all weights as one vector: AdamW turns rounding noise in a near-zero gradient into a step of about lr, which
    # is a large relative change of a small tensor and a small one of the model
    a, b = (torch.cat([w[k].double().flatten().cpu() for k in keys]) for w in (ref, got))
    drift = float((b - a).norm() / a.norm())
    if not ops:
        assert exact, f"not bit-exact though no op warned: relative weight difference {drift:.2e}"
    else:  # atomic-add reductions in these ops' backward: the weights drift by rounding
        assert drift <= 1e-3, f"relative weight difference {drift:.2e}; nondeterministic ops: {ops}"


def test_the_feature_cache_built_on_the_gpu_holds_the_cpu_features(device, tmp_path):
    torch.manual_seed(0)
    enc_model = build_model(compose(["experiment=smoke", "image.checkpoint=null"]))
    path = tmp_path / "yolox.pth"
    torch.save({"meta": {"test": True}, "state_dict": state_dict_of(enc_model.camera.encoder)}, path)
    cfg = compose(["experiment=smoke", f"image.checkpoint={path}", "image.freeze=true", "image.norm_eval=true",
                   f"paths.data_dir={tmp_path / 'data'}"])
    cpu_enc = build_model(cfg).camera.encoder.eval()
    gpu_enc = build_model(cfg).camera.encoder.eval().to(device)
    batches = [make_batch(cfg, batch_size=2, seed=i) for i in range(2)]
    batches = [type(b)(**{**b.__dict__, "frame_ids": tuple(f"{k}{f}" for f in b.frame_ids)})
               for k, b in enumerate(batches)]
    ids = [f for b in batches for f in b.frame_ids]
    mean, std = cfg.dataset.image_mean, cfg.dataset.image_std
    for b in batches:  # the encoder's outputs: fp32 rounding apart
        for c, g in zip(neck_outputs(cpu_enc, b, mean, std), neck_outputs(gpu_enc, b, mean, std)):
            assert g.device.type == "cpu" and g.shape == c.shape
            torch.testing.assert_close(g, c, rtol=1e-4, atol=1e-5)
    a = FeatureCache.ensure(cfg, cpu_enc, lambda: batches, ids, tmp_path / "cpu", "fp16")
    b = FeatureCache.ensure(cfg, gpu_enc, lambda: batches, ids, tmp_path / "gpu", "fp16")
    for la, lb in zip(a.get(ids), b.get(ids)):  # stored in fp16: equal up to one fp16 rounding step
        torch.testing.assert_close(lb, la, rtol=2.0**-10, atol=1e-5)
