"""The Trainer: one configuration trained with per-epoch official validation, best/last checkpoints and
exact resumption; the epoch sampler and Adam momentum cycle it uses."""

from __future__ import annotations

import copy
import inspect
import json
import logging
import math
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import torch
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import ConcatDataset, DataLoader, Sampler
from tqdm import tqdm

from lxl.build import build_model
from lxl.data.pipeline import build_dataset, build_transforms, ensure_dataset, feature_stats
from lxl.data.stats import default_cache_dir
from lxl.data.torch_data import Collate, FrameDataset
from lxl.eval import flatten as flatten_metrics
from lxl.eval import metric_names as mn
from lxl.harness import checkpoint as ckpt
from lxl.harness import pretrain
from lxl.harness.config import config_hash, flatten, resolved_container, resume_mismatch
from lxl.harness.feature_cache import AttachedLoader, FeatureCache
from lxl.harness.predict import evaluate_predictions, predict_split
from lxl.harness.recipe import WeightEMA, precise_batchnorm, scheduler_interval
from lxl.harness.runtime import (
    PRECISIONS,
    DistInfo,
    StopRequest,
    barrier,
    default_run_name,
    git_commit,
    hydra_choices,
    parameter_counts,
    pick_device,
    resolve_precision,
    use_determinism,
    visualise,
)
from lxl.harness.steps import build_optimizer, optimizer_step
from lxl.harness.sweep_file import ROW_GROUP
from lxl.io import write_json_atomic
from lxl.model import set_fast_kernels
from lxl.track.ui import ROW_TAG

log = logging.getLogger("lxl.harness.train")


class EpochSampler(Sampler[int]):
    """Deterministic epoch order (a permutation seeded by ``(seed, epoch)``), sharded over ranks like
    ``DistributedSampler`` (padded by wrapping around), starting at batch ``start_batch`` of this rank (resume)."""

    def __init__(self, n: int, seed: int, epoch: int, shuffle: bool, rank: int = 0, world: int = 1,
                 batch_size: int = 1, start_batch: int = 0) -> None:
        self.n, self.seed, self.epoch, self.shuffle = n, seed, epoch, shuffle
        self.rank, self.world, self.batch_size, self.start_batch = rank, world, batch_size, start_batch

    def indices(self) -> list[int]:
        if self.shuffle:
            g = torch.Generator().manual_seed(self.seed * 100003 + self.epoch)
            order = torch.randperm(self.n, generator=g).tolist()
        else:
            order = list(range(self.n))
        total = math.ceil(self.n / self.world) * self.world
        order += order[: total - len(order)]
        mine = order[self.rank:total:self.world]
        return mine[self.start_batch * self.batch_size:]

    def __iter__(self):
        return iter(self.indices())

    def __len__(self) -> int:
        return len(self.indices())


class CyclicBeta1:
    """mmcv's cyclic momentum for Adam-type optimisers: beta1 follows a cosine from its base value to
    ``base * target_ratio[0]`` over the first ``step_ratio_up`` of the iterations and back to
    ``base * target_ratio[1]``. Stateless in the step, so resuming needs no extra state.

    Args:
        optimizer: an Adam-type optimiser (``betas`` in its parameter groups).
        total_steps: the iterations of the whole schedule.
        target_ratio: beta1 / base beta1 at the end of the first phase and at the end of the schedule.
        step_ratio_up: the fraction of ``total_steps`` spent going to ``target_ratio[0]``.

    Values: ``optim.momentum_cycle`` in ``conf/optim/``.
    """

    def __init__(self, optimizer, total_steps: int, target_ratio: tuple[float, float], step_ratio_up: float) -> None:
        self.opt = optimizer
        self.base = [g["betas"][0] for g in optimizer.param_groups]
        self.total = max(int(total_steps), 1)
        self.ratio = tuple(float(r) for r in target_ratio)
        self.up = float(step_ratio_up)

    def factor(self, step: int) -> float:
        up_steps = max(int(self.up * self.total), 1)
        if step < up_steps:
            a, b, t = 1.0, self.ratio[0], step / up_steps
        else:
            a, b, t = self.ratio[0], self.ratio[1], min((step - up_steps) / max(self.total - up_steps, 1), 1.0)
        return b + (a - b) * (1 + math.cos(math.pi * t)) / 2  # cosine annealing from a to b

    def apply(self, step: int) -> None:
        f = self.factor(step)
        for g, base in zip(self.opt.param_groups, self.base):
            g["betas"] = (base * f, g["betas"][1])


# ------------------------------------------------------------------------------------------------ trainer ---


@dataclass
class TrainState:
    epoch: int = 0  # epochs completed
    step_in_epoch: int = 0  # optimiser steps done in the current epoch
    global_step: int = 0
    best_metric: float = -1.0
    best_epoch: int = -1
    mlflow_run_id: str = ""
    history: list = field(default_factory=list)  # per-epoch summaries


class Trainer:
    """Trains one configuration, validating with the official metrics and keeping the best checkpoint."""

    def __init__(self, cfg: DictConfig, run_dir: Path, tracker, dist: DistInfo) -> None:
        self.cfg, self.run_dir, self.tracker, self.dist = cfg, run_dir, tracker, dist
        self.tc = cfg.trainer
        self.device = pick_device(self.tc.device)
        use_determinism(bool(self.tc.get("deterministic", False)))
        if self.device.type == "cuda" and dist.group:
            torch.cuda.set_device(dist.local_rank)
            self.device = torch.device("cuda", dist.local_rank)
        self.precision = resolve_precision(str(self.tc.precision), self.device)
        if self.precision != self.tc.precision:
            log.info("trainer.precision=%s: %s on this %s (%s)", self.tc.precision, self.precision, self.device.type,
                     "native bf16" if self.precision == "bf16" else "no native bf16: fp32")
        self.autocast = PRECISIONS[self.precision]
        self.hash = config_hash(cfg)
        self.ckpt_dir = run_dir / ckpt.CHECKPOINT_DIR
        self.progress = bool(self.tc.progress) and dist.main
        self.protocol = str(cfg.dataset.kind)
        self.stop = StopRequest()

    # --- setup ----------------------------------------------------------------------------------------------
    def setup(self) -> None:
        cfg = self.cfg
        torch.manual_seed(int(cfg.seed) + self.dist.rank)
        if self.dist.main:
            ensure_dataset(cfg, progress=self.progress)
            feature_stats(cfg, progress=self.progress)
            # image.checkpoint=pretrain -> the lxl-pretrain file (made on first use, under its lock)
            self.model_cfg = pretrain.resolve_image_checkpoint(cfg, progress=self.progress)
        barrier(self.dist)
        if not self.dist.main:
            self.model_cfg = pretrain.resolve_image_checkpoint(cfg)  # the file rank 0 made
        self.stats = feature_stats(cfg)
        self.train_set = build_dataset(cfg, cfg.dataset.train_split, True, self.stats, seed=int(cfg.seed))
        self.val_set = build_dataset(cfg, cfg.dataset.val_split, False, self.stats)
        if self.tc.limit_val_frames:
            reader = copy.copy(self.val_set.reader)
            reader.frame_ids = reader.frame_ids[: int(self.tc.limit_val_frames)]
            self.val_set.reader = reader
        self.collate = Collate(tuple(cfg.dataset.classes), with_images=self.train_set.reader.images)
        self.model = build_model(self.model_cfg).to(self.device)
        fast_step = bool(self.tc.get("fast_step", False))
        if fast_step:  # docs/performance.md §7: equal within fp32 rounding, faster on the CPU
            log.info("trainer.fast_step=true: %d modules on their fast kernels, the optimiser fused where torch has "
                     "it", set_fast_kernels(self.model))
        if self.dist.main:  # where the image encoder comes from: the run's log and the MLflow tag image_encoder
            pretrain.report_encoder(self.model_cfg, self.model, self.tracker)
        # A preset's feature cache applies to the models that have image features: LXL-R trains without one.
        self.features = self.feature_cache() if self.tc.feature_cache and self.model.camera is not None else None
        if self.tc.feature_cache and self.features is None:
            log.info("trainer.feature_cache=%s: a radar-only model has no image features to cache",
                     self.tc.feature_cache)
        self.train_collate = self.val_collate = self.collate
        self.val_predict_set = self.val_set  # what validation predicts from (visualise reads self.val_set)
        if self.features is not None:  # training and validation read the cached features: no image is decoded
            reader = copy.copy(self.train_set.reader)
            reader.images = False  # the image size then comes from the file's header
            self.train_set.reader = reader
            self.train_collate = self.val_collate = Collate(tuple(cfg.dataset.classes), with_images=False)
            self.val_predict_set = copy.copy(self.val_set)
            self.val_predict_set.reader = copy.copy(self.val_set.reader)
            self.val_predict_set.reader.images = False  # the drawn frames' images come from self.val_set
        self.net = self.model
        if self.dist.group:
            ids = [self.device.index] if self.device.type == "cuda" else None
            self.net = DistributedDataParallel(self.model, device_ids=ids)
        params = [p for p in self.model.parameters() if p.requires_grad]
        self.opt = build_optimizer(cfg.optim.optimizer, params, fused=fast_step)
        per_rank = math.ceil(len(self.train_set) / self.dist.world)
        self.steps_per_epoch = math.ceil(per_rank / int(self.tc.batch_size))
        total = self.steps_per_epoch * int(self.tc.epochs)
        if self.tc.max_steps:
            total = min(total, int(self.tc.max_steps))
        self.total_steps = total  # the run's budget: what a step schedule (WarmupLinearLR) ends at
        factory = instantiate(cfg.optim.scheduler)
        wants_total = "total_steps" in inspect.signature(factory.func).parameters
        self.sched = factory(self.opt, total_steps=total) if wants_total else factory(self.opt)
        self.sched_interval = scheduler_interval(self.sched)
        self.ema = WeightEMA(self.model, total, float(self.tc.ema)) if self.tc.get("ema") else None
        mc = cfg.optim.get("momentum_cycle")
        self.momentum = (CyclicBeta1(self.opt, total, tuple(mc.target_ratio), float(mc.step_ratio_up))
                         if mc is not None and mc.enabled else None)
        self.scaler = torch.amp.GradScaler("cuda") if (self.autocast == torch.float16 and
                                                       self.device.type == "cuda") else None
        self.state = TrainState()
        self.last_val: tuple[int, list] | None = None  # (epoch, predictions) of the last epoch's validation
        # The model's BEV flips draw from the global RNG; building a model (and its plugin) draws from it too, a
        # different amount per model. Reseeding here gives every model of one seed the same flips, step for step,
        # as the data order and point flips already are (they have their own generators): the rows of a sweep
        # differ by their model only, which is what makes the report's paired differences paired.
        torch.manual_seed(int(cfg.seed) + self.dist.rank)

    def feature_cache(self) -> FeatureCache:
        """The frozen neck outputs of every train and val frame, computed once per (checkpoint, dataset, image
        scale, storage) into ``<cache_dir>/features/`` (one writer; parallel jobs wait and read)."""
        cfg = self.model_cfg
        readers = [self.train_set.reader, self.val_set.reader]
        ids = list(dict.fromkeys(fid for r in readers for fid in r.frame_ids))

        def batches():  # every frame once, without augmentation (the flip leaves the image as it is anyway)
            plain = build_transforms(cfg, False, self.stats)
            frames = ConcatDataset([FrameDataset(r, plain) for r in readers])
            # its own generator: iterating a loader draws a seed, which must not shift the run's global RNG
            return DataLoader(frames, batch_size=int(self.tc.eval_batch_size), shuffle=False,
                              num_workers=int(self.tc.num_workers), collate_fn=self.collate,
                              generator=torch.Generator().manual_seed(0))

        cache_dir = cfg.paths.cache_dir or default_cache_dir()
        return FeatureCache.ensure(cfg, self.model.camera.encoder if self.model.camera else None, batches, ids,
                                   cache_dir, str(self.tc.feature_cache), progress=self.progress, log=log.info)

    def with_features(self, loader):
        """``loader``'s batches with their cached neck outputs attached (the loader itself when not caching)."""
        return loader if self.features is None else AttachedLoader(loader, self.features)

    # --- checkpoints ------------------------------------------------------------------------------------------
    def checkpoint(self, model: torch.nn.Module | None = None) -> dict:
        """The training state; ``model``: whose weights go under ``"model"`` (default the trained model; the best
        checkpoint stores the evaluated one, the EMA with its precise statistics when those are on)."""
        s = self.state
        extra = {"ema": self.ema.state_dict()} if self.ema is not None else {}
        if self.scaler is not None:  # fp16 on CUDA: the loss scale and its growth tracker resume too
            extra["grad_scaler"] = self.scaler.state_dict()
        return {
            **extra,
            "model": (model if model is not None else self.model).state_dict(), "optimizer": self.opt.state_dict(),
            "scheduler": self.sched.state_dict(),
            "rng": ckpt.rng_state(), "epoch": s.epoch, "step_in_epoch": s.step_in_epoch,
            "global_step": s.global_step, "best_metric": s.best_metric, "best_epoch": s.best_epoch,
            "mlflow_run_id": self.tracker.run_id or "", "history": json.dumps(s.history), "config_hash": self.hash,
            # the config the model was built from (image.checkpoint=pretrain as its file, which lxl-eval reads)
            "config": OmegaConf.to_yaml(OmegaConf.create(resolved_container(self.model_cfg))),
            # the train split's point-feature normalisation: lxl-predict / lxl-export need it away from the dataset
            "feature_stats": json.dumps(self.stats),
        }

    def save(self, name: str = ckpt.LAST, model: torch.nn.Module | None = None) -> None:
        if self.dist.main:
            ckpt.save_atomic(self.checkpoint(model), self.ckpt_dir / name)

    def restore(self, c: dict, path: Path) -> None:
        """Continue from a loaded checkpoint (its configuration was checked by :meth:`resume_point`)."""
        self.model.load_state_dict(c["model"])
        self.opt.load_state_dict(c["optimizer"])
        self.sched.load_state_dict(c["scheduler"])
        if self.ema is not None:
            self.ema.load_state_dict(c["ema"])
        if self.scaler is not None and "grad_scaler" in c:
            self.scaler.load_state_dict(c["grad_scaler"])
        ckpt.set_rng_state(c["rng"])
        self.state = TrainState(epoch=c["epoch"], step_in_epoch=c["step_in_epoch"], global_step=c["global_step"],
                                best_metric=c["best_metric"], best_epoch=c["best_epoch"],
                                mlflow_run_id=c["mlflow_run_id"], history=json.loads(c["history"]))
        log.info("resumed from %s at epoch %d, step %d", path, self.state.epoch, self.state.global_step)

    # --- loops ----------------------------------------------------------------------------------------------------
    def train_loader(self, epoch: int, start_batch: int) -> DataLoader:
        self.train_set.set_epoch(epoch)
        bs = int(self.tc.batch_size)
        sampler = EpochSampler(len(self.train_set), int(self.cfg.seed), epoch, True, self.dist.rank, self.dist.world,
                               bs, start_batch)
        g = torch.Generator().manual_seed(int(self.cfg.seed) * 7919 + epoch)  # worker seeds, not the global RNG
        return DataLoader(self.train_set, batch_size=bs, sampler=sampler, num_workers=int(self.tc.num_workers),
                          collate_fn=self.train_collate, generator=g, persistent_workers=False)

    def val_loader(self) -> DataLoader:
        return DataLoader(self.val_predict_set, batch_size=int(self.tc.eval_batch_size), shuffle=False,
                          num_workers=int(self.tc.num_workers), collate_fn=self.val_collate)

    def train_epoch(self, epoch: int) -> dict[str, float]:
        s = self.state
        self.model.train()
        sums: dict[str, float] = defaultdict(float)
        n = 0
        loader = self.with_features(self.train_loader(epoch, s.step_in_epoch))
        bar = tqdm(loader, desc=f"epoch {epoch + 1}/{self.tc.epochs}", unit="it", disable=not self.progress,
                   initial=s.step_in_epoch, total=self.steps_per_epoch, leave=False)
        t0 = time.perf_counter()
        for batch in bar:
            self.stop.deferred = True  # a signal now waits for the end of this step
            if self.momentum is not None:
                self.momentum.apply(s.global_step)
            batch = batch.to(self.device)
            with torch.autocast(self.device.type, dtype=self.autocast, enabled=self.autocast is not None):
                losses = self.net(batch)
            loss = losses["loss"]
            if not torch.isfinite(loss):
                raise FloatingPointError(f"non-finite loss {loss.item()} at step {s.global_step}: "
                                         f"{ {k: float(v) for k, v in losses.items()} }")
            optimizer_step(self.model, self.opt, loss, float(self.tc.grad_clip), self.scaler)
            if self.sched_interval == "step":
                self.sched.step()
            if self.ema is not None:
                self.ema.update(self.model)
            s.global_step += 1
            s.step_in_epoch += 1
            vals = {k: float(v.detach()) for k, v in losses.items()}
            for k, v in vals.items():
                sums[k] += v
            n += 1
            rate = n / max(time.perf_counter() - t0, 1e-9)
            bar.set_postfix(loss=f"{vals['loss']:.3f}", it_s=f"{rate:.2f}")
            if s.global_step % int(self.tc.log_every) == 0:
                self.tracker.log_metrics({**{f"train/{k}": v for k, v in vals.items()},
                                          "train/lr": self.opt.param_groups[0]["lr"]}, step=s.global_step)
            if self.tc.checkpoint_every and s.global_step % int(self.tc.checkpoint_every) == 0:
                self.save()
            self.stop.deferred = False
            if self.stop.signum is not None:  # stop requested during the step: keep it, then stop
                self.save()
                bar.close()
                self.stop.check()
            if self.tc.max_steps and s.global_step >= int(self.tc.max_steps):
                break
        bar.close()
        return {k: v / max(n, 1) for k, v in sums.items()}

    def validate(self, breakdowns: bool = False, out_dir: Path | None = None, preds=None):
        """Official metrics on the validation split (rank 0); returns (metrics, predictions). ``preds``: the
        current model's predictions of the split, when already made (they are then only evaluated)."""
        if preds is None:
            preds = predict_split(self.evaluated_model(), self.with_features(self.val_loader()), self.val_set.reader,
                                  self.device, progress=self.progress, autocast_dtype=self.autocast)
        kw = {}
        if breakdowns:
            kw = {"distance_bins": list(self.tc.distance_bins) if self.tc.distance_bins else None,
                  "tag_key": self.tc.tag_key or None}
        ev = self.cfg.evaluation
        metrics = evaluate_predictions(preds, self.val_set.reader, out_dir=out_dir,
                                       valid_box_range=tuple(self.cfg.grid.pcr) if ev.valid_box_filter else None,
                                       exact_iou=bool(ev.exact_iou), **kw)
        return metrics, preds

    def evaluated_model(self) -> torch.nn.Module:
        """The model validation predicts with, made by :meth:`prepare_evaluation`: the trained model, or its EMA
        (``trainer.ema``), with precise BatchNorm statistics (``trainer.precise_bn``) in a copy."""
        return self._evaluated if getattr(self, "_evaluated", None) is not None else self.model

    def prepare_evaluation(self) -> None:
        """Set :meth:`evaluated_model` for the weights of now: the EMA's (or the model's), and with
        ``trainer.precise_bn = N`` a copy of them whose trainable BatchNorm statistics are recomputed over N training
        batches of the epoch just trained. The global RNG (BEV flips) is saved and restored around it, so training
        continues exactly as without it."""
        model = self.ema.module if self.ema is not None else self.model
        n = int(self.tc.get("precise_bn") or 0)
        if n:
            model = copy.deepcopy(model)
            rng = ckpt.rng_state()
            loader = self.with_features(self.train_loader(max(self.state.epoch - 1, 0), 0))

            def forward(m, batch):
                with torch.autocast(self.device.type, dtype=self.autocast, enabled=self.autocast is not None):
                    m(batch.to(self.device))

            used = precise_batchnorm(model, loader, forward, n)
            ckpt.set_rng_state(rng)
            log.info("precise BatchNorm statistics over %d training batches", used)
        self._evaluated = model.eval()

    def resume_point(self) -> tuple[Path | None, dict | None]:
        """The checkpoint to continue (``resume=true``), loaded once and checked against this configuration
        before anything else is touched (the MLflow run included)."""
        path = ckpt.last_path(self.run_dir)
        if not (self.cfg.resume and path.is_file()):
            if self.cfg.resume:
                log.info("resume=true: no checkpoint under %s yet; starting a new run", self.run_dir)
            return None, None
        c = ckpt.load(path, map_location=self.device)
        if c.get("config_hash") != self.hash:
            raise resume_mismatch(path, c.get("config_hash"), self.hash)
        return path, c

    def fit(self) -> dict:
        resume_from, resumed = self.resume_point()
        final_file = self.run_dir / "final_metrics.json"
        if resumed is not None and final_file.is_file():
            done = json.loads(final_file.read_text())
            if done.get("config_hash") == self.hash:  # nothing left to do: leave the finished run as it is
                log.info("resume=true: %s is a finished run (final_metrics.json); nothing to do", self.run_dir)
                return {**done, "already_finished": True}
        self.start_tracking(resumed)
        self.setup()
        if resumed is not None:
            self.restore(resumed, resume_from)
        del resumed
        self.tracker.log_params(parameter_counts(self.model))
        s = self.state
        epochs = int(self.tc.epochs)
        done = bool(self.tc.max_steps) and s.global_step >= int(self.tc.max_steps)
        while s.epoch < epochs and not done:
            epoch = s.epoch
            t0 = time.perf_counter()
            losses = self.train_epoch(epoch)
            done = bool(self.tc.max_steps) and s.global_step >= int(self.tc.max_steps)
            if self.sched_interval == "epoch":
                self.sched.step()
            s.epoch, s.step_in_epoch = epoch + 1, 0
            summary = {"epoch": s.epoch, "step": s.global_step, "time_s": round(time.perf_counter() - t0, 1),
                       **{f"loss/{k}": round(v, 4) for k, v in losses.items()}}
            last_epoch = s.epoch == epochs or done
            val_every = int(self.tc.val_every)
            if self.dist.main and ((val_every and s.epoch % val_every == 0) or last_epoch):
                self.prepare_evaluation()
                metrics, preds = self.validate()
                # the last epoch's predictions, kept for the final evaluation when this epoch is the best one
                self.last_val = (s.epoch, preds) if last_epoch else None
                score = mn.primary_score(metrics, self.protocol)
                summary.update({f"{r}/mAP_3d": round(float(metrics[r][mn.map_key(mn.METRIC_3D)]), 2)
                                for r in mn.PROTOCOL_REGIONS[self.protocol]})
                self.tracker.log_metrics({f"val/{k}": v for k, v in flatten_metrics(metrics).items()}, step=s.epoch)
                if keeps_checkpoint(score, s.best_metric, str(self.tc.get("final_checkpoint", "best"))):
                    s.best_metric, s.best_epoch = score, s.epoch
                    self.save(ckpt.BEST, self.evaluated_model())
                self._evaluated = None  # the next validation makes its own (the EMA moves on)
            self.tracker.log_metrics({f"epoch/{k}": v for k, v in losses.items()}, step=s.epoch)
            s.history.append(summary)
            self.save()
            barrier(self.dist)
            if self.dist.main:
                log.info("epoch %s", " ".join(f"{k}={v}" for k, v in summary.items()))
        return self.finish(losses=s.history[-1] if s.history else {})

    def start_tracking(self, resumed: dict | None) -> None:
        """Open the MLflow run (before anything can fail, so that a failure is recorded): the run of the
        checkpoint being resumed, else a new one with the config as params and the tags."""
        cfg = self.cfg
        if resumed is not None:
            run_id = resumed.get("mlflow_run_id")
            if run_id:
                self.tracker.attach(run_id)
                return
        commit = git_commit()
        tags = {"config_hash": self.hash, "kind": "train", "view_transform": cfg.view_transform.name,
                "model": cfg.model.name, "seed": cfg.seed, "git_commit": commit,
                "mlflow.source.git.commit": commit, "dataset": cfg.dataset.kind,
                "synthetic": cfg.dataset.get("synth") is not None, "run_dir": str(self.run_dir),
                "valid_box_filter": bool(cfg.evaluation.valid_box_filter), "precision": self.precision}
        ch = hydra_choices()
        tags["preset"] = ch.get("experiment", "none")
        if cfg.tracking.sweep:
            tags["sweep"] = cfg.tracking.sweep
        if ch.get(ROW_GROUP):
            tags[ROW_TAG] = ch[ROW_GROUP]  # the sweep table's row: the report's row name (lxl.track.ui's views)
        self.tracker.start(default_run_name(cfg, self.run_dir), tags=tags, parent_run_id=cfg.tracking.parent_run_id)
        self.tracker.ensure_views(str(cfg.dataset.kind))
        params = {k: v for k, v in flatten(resolved_container(cfg)).items()}
        params.update({f"choice/{k}": v for k, v in ch.items()})
        params["view_transform"] = cfg.view_transform.name
        self.tracker.log_params(params)
        if self.dist.main:
            (self.run_dir).mkdir(parents=True, exist_ok=True)
            (self.run_dir / "config_resolved.yaml").write_text(
                OmegaConf.to_yaml(OmegaConf.create(resolved_container(cfg))))
            self.tracker.log_artifact(self.run_dir / "config_resolved.yaml")

    def finish(self, losses: dict) -> dict:
        """Final evaluation of the best checkpoint with breakdowns, artifacts and ``final_metrics.json``."""
        s = self.state
        if not self.dist.main:
            return {}
        best = self.ckpt_dir / ckpt.BEST
        last = self.last_val
        reuse = last is not None and last[0] == s.best_epoch  # the model in memory is the best checkpoint's
        if best.exists() and not reuse:
            self.model.load_state_dict(ckpt.load(best, map_location=self.device)["model"])
        if reuse:
            log.info("final evaluation: the predictions of epoch %d, the best checkpoint's (not predicted again)",
                     s.best_epoch)
        pred_dir = self.run_dir / "predictions"
        metrics, preds = self.validate(breakdowns=True, out_dir=pred_dir, preds=last[1] if reuse else None)
        self.last_val = None
        metrics[mn.META]["valid_box_filter"] = bool(self.cfg.evaluation.valid_box_filter)
        final = {**metrics, "losses": {k: v for k, v in losses.items() if k.startswith("loss/")},
                 "best_epoch": s.best_epoch, "epochs": s.epoch, "steps": s.global_step,
                 "steps_per_epoch": self.steps_per_epoch, "config_hash": self.hash}
        write_json_atomic(self.run_dir / "final_metrics.json", final)
        self.tracker.log_metrics({f"final/{k}": v for k, v in flatten_metrics(metrics).items()}, step=s.epoch)
        self.tracker.log_artifact(self.run_dir / "final_metrics.json")
        if best.exists():
            self.tracker.log_artifact(best, "checkpoints")
        self.tracker.log_artifacts(pred_dir, "predictions")
        vis_dir = self.run_dir / "vis"
        paths = visualise(self.val_set, preds, vis_dir, int(self.tc.visualise_frames), self.cfg)
        if paths:
            self.tracker.log_artifacts(vis_dir, "vis")
        log.info("final %s", " ".join(f"{r}/mAP_3d={metrics[r]['mAP_3d']:.2f}" for r in metrics if r != "meta"))
        print(closing_summary(metrics, s.best_epoch, self.run_dir, self.tracker), flush=True)
        return final

def keeps_checkpoint(score: float, best: float, final_checkpoint: str) -> bool:
    """Whether a validation's model becomes the kept (``best.pt``) one that the final evaluation evaluates:
    ``final_checkpoint="best"`` when its score beats the best so far, ``"last"`` always (the end's model is
    evaluated, chosen by no validation)."""
    return final_checkpoint == "last" or score > best


def closing_summary(metrics: dict, best_epoch: int, run_dir: Path, tracker) -> str:
    """What the user reads at the end of ``lxl-train``: the official table, the best epoch, where everything is."""
    from lxl.eval.formatting import format_table

    lines = [format_table(metrics), f"best epoch: {best_epoch}", f"run folder: {run_dir}"]
    if tracker.run_id:
        lines.append(f"MLflow run: {tracker.run_id}")
        lines.append("MLflow UI:  " + tracker.ui_hint().replace("\n", "\n            "))
    return "\n".join(lines)
