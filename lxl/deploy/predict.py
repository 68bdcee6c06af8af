"""Prediction on a folder of frames (a recording or a dataset in the real VoD / TJ4DRadSet layout): KITTI prediction
files, optional pictures, resumable, bad frames reported and skipped (``lxl-predict``).

The output folder, made by this module, holds:

* ``predictions/<id>.txt``: one KITTI prediction file per frame, exactly as ``lxl-eval`` writes them (LXL's
  valid-box filter when the checkpoint's ``evaluation.valid_box_filter`` is on; an empty file for no detection),
  each written atomically, so a killed run leaves only whole files;
* ``vis/<id>.png`` (``vis=true``): :func:`lxl.deploy.vis.frame_picture`;
* ``predict.json``: what made the folder (checkpoint, its size and modification time, input folder, frames);
  a later run into the same folder must name the same checkpoint and input, and skips the frames whose
  prediction file exists (resuming); any other existing folder is refused;
* ``summary.json`` (rewritten at the end of every run): frames predicted, skipped, bad (with the reason), time.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from lxl.errors import ConfigError, DataFormatError
from lxl.io import write_bytes_atomic, write_json_atomic, write_text_atomic

MARKER = "predict.json"
SUMMARY = "summary.json"
PRED_DIR = "predictions"
VIS_DIR = "vis"


@dataclass
class PredictSummary:
    """What a run did: frame ids predicted, skipped (already written), bad (id -> one-line reason)."""

    predicted: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    bad: dict[str, str] = field(default_factory=dict)
    seconds: float = 0.0  # wall time of the predicted frames (reading, model, writing)

    @property
    def frames_per_second(self) -> float:
        return len(self.predicted) / self.seconds if self.seconds > 0 else float("nan")

    def as_dict(self) -> dict:
        return {"predicted": len(self.predicted), "skipped_already_written": len(self.skipped),
                "bad": dict(self.bad), "seconds": self.seconds, "frames_per_second": self.frames_per_second}


IDENTITY = ("checkpoint", "checkpoint_bytes", "checkpoint_mtime_ns", "parts", "input", "split", "backend", "vis")


def identity_of(source: Path, input_dir: Path, split: str | None, backend: str, parts: tuple[Path, ...] = (),
                vis: bool = False) -> dict:
    """What a prediction folder was made with: the model file (path, size, modification time; for a gate file also
    its two checkpoints'), the input, the split, the backend and whether pictures are drawn."""
    def stamp(p: Path) -> list:
        st = Path(p).stat()
        return [str(Path(p).resolve()), st.st_size, st.st_mtime_ns]

    path, size, mtime = stamp(source)
    return {"checkpoint": path, "checkpoint_bytes": size, "checkpoint_mtime_ns": mtime,
            "parts": [stamp(p) for p in parts], "input": str(input_dir.resolve()), "split": split,
            "backend": backend, "vis": bool(vis)}


def prepare_output(out: Path, identity: dict) -> bool:
    """Create ``out`` (True) or accept it as an earlier run of the same prediction (False: resume).

    Raises:
        ConfigError: ``out`` exists and is not such a folder (lxl-predict writes only into folders it made).
    """
    marker = out / MARKER
    if out.exists() or out.is_symlink():
        if not out.is_dir() or not marker.is_file():
            raise ConfigError("output", "a new folder, or one an earlier lxl-predict made (it has predict.json)",
                              f"{out}: exists and lxl-predict did not make it")
        try:
            earlier = json.loads(marker.read_text())
        except (OSError, ValueError) as e:
            raise ConfigError("output", "a folder with a readable predict.json", f"{marker}: {e}") from None
        for k in IDENTITY:
            if earlier.get(k) != identity[k]:
                raise ConfigError("output", f"the folder of a prediction with the same {k} (to resume it)",
                                  f"{out}: made with {k}={earlier.get(k)!r}, this run has {identity[k]!r} "
                                  "(pass output=DIR for a new folder)")
        return False
    out.mkdir(parents=True)
    write_json_atomic(marker, identity)
    return True


def _reason(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return f"{type(e).__name__}: {text[0] if text else ''}" if not isinstance(e, DataFormatError) else str(e)


def check_image_shape(deployed, ds, collate) -> None:
    """An ONNX graph takes the padded image size it was traced at: frames of another size are refused in one line
    before anything is written (the first frame that loads decides; a frame that does not load is a bad frame)."""
    want = getattr(deployed.runner, "image_shape", None)
    if want is None:
        return
    for i in range(len(ds)):
        try:
            batch = collate([ds[i]])
        except Exception:  # noqa: BLE001 - a bad frame: reported when its turn comes
            continue
        got = tuple(int(v) for v in batch.images.shape[-2:])
        if got != tuple(want):
            raise ConfigError("checkpoint", f"an ONNX graph traced for these frames' padded image size {got[0]}x"
                              f"{got[1]} (re-export it on one of them: lxl-export --dataset-root)",
                              f"{deployed.source}: traced at {want[0]}x{want[1]}")
        return


def open_input(cfg, input_dir: Path, split: str | None):
    """The reader of ``input_dir`` in the checkpoint's dataset layout; every frame of the folder when ``split``
    is None; labels optional."""
    from lxl.data.pipeline import needs_true_depth
    from lxl.data.readers import open_dataset

    try:
        return open_dataset(input_dir, dataset=str(cfg.dataset.kind), split=split, radar=cfg.dataset.radar,
                            images=bool(cfg.dataset.images) and "camera" in cfg.model.modalities,
                            depth_maps=needs_true_depth(cfg), labels_optional=True)
    except DataFormatError as e:
        raise ConfigError("input", f"a folder in the {cfg.dataset.kind} layout the checkpoint was trained on",
                          str(e)) from None


def predict_folder(deployed, input_dir: str | Path, output: str | Path, split: str | None = None,
                   vis: bool = False, vis_score: float = 0.3, progress: bool = True, device: str = "cpu",
                   max_frames: int | None = None, log: Callable[[str], None] = print) -> PredictSummary:
    """Predict every frame of ``input_dir`` (or of its ``split``) with a :class:`lxl.deploy.load.Deployed`
    detector into ``output`` (see the module docstring)."""
    import cv2
    import torch
    from tqdm import tqdm

    from lxl.data.pipeline import build_transforms
    from lxl.data.torch_data import Collate, FrameDataset
    from lxl.deploy.vis import frame_picture
    from lxl.eval.export import filter_valid_predictions, frame_filename, prediction_lines
    from lxl.harness.predict import frame_predictions

    cfg = deployed.cfg
    input_dir, out = Path(input_dir).expanduser(), Path(output).expanduser()
    reader = open_input(cfg, input_dir, split)
    if max_frames is not None:
        reader.frame_ids = reader.frame_ids[:max(int(max_frames), 0)]
    if not reader.frame_ids:
        raise ConfigError("input", "a folder with radar frames", f"{input_dir}: no frame")
    ds = FrameDataset(reader, build_transforms(cfg, False, deployed.stats))
    collate = Collate(tuple(cfg.dataset.classes), with_images=reader.images)
    check_image_shape(deployed, ds, collate)
    prepare_output(out, identity_of(deployed.source, input_dir, split, deployed.backend, deployed.parts, vis))
    pcr = tuple(float(v) for v in cfg.grid.pcr)
    valid_filter = bool(cfg.evaluation.valid_box_filter)
    name = reader.spec.name
    summary = PredictSummary()
    todo = []
    for i, fid in enumerate(reader.frame_ids):
        if (out / PRED_DIR / frame_filename(fid, name)).is_file():
            summary.skipped.append(fid)
        else:
            todo.append((i, fid))
    if summary.skipped:
        log(f"lxl-predict: {len(summary.skipped)} of {len(reader)} frames already written in {out}: skipped")
    dev = torch.device(device)
    bar = tqdm(todo, desc="predict", unit="frame", disable=not progress)
    for i, fid in bar:
        t0 = time.perf_counter()
        try:
            sample = ds[i]
            batch = collate([sample]).to(dev)
            with torch.no_grad():
                dets = deployed.predict(batch)
            pred = frame_predictions(reader, batch, dets)[fid]
            if valid_filter:
                pred = filter_valid_predictions(pred, pcr)
            lines = prediction_lines(pred)
            if vis:  # what the file holds (after the valid-box filter)
                pic = frame_picture(sample, pred.boxes, pred.scores, list(pred.names), pcr,
                                    tuple(cfg.dataset.classes), vis_score, title=f"frame {fid}")
                ok, png = cv2.imencode(".png", pic)
                if not ok:
                    raise OSError(f"{fid}: OpenCV could not encode the picture")
                write_bytes_atomic(out / VIS_DIR / f"{fid}.png", png.tobytes())
            # the prediction file last: its existence is what marks the frame done
            write_text_atomic(out / PRED_DIR / frame_filename(fid, name), "".join(f"{s}\n" for s in lines))
        except (KeyboardInterrupt, SystemExit):
            raise
        except Exception as e:  # a bad frame never aborts the run: it is named, skipped and listed at the end
            summary.bad[fid] = _reason(e)
            bar.write(f"lxl-predict: frame {fid}: skipped ({summary.bad[fid]})")
            continue
        summary.seconds += time.perf_counter() - t0
        summary.predicted.append(fid)
        bar.set_postfix(fps=f"{summary.frames_per_second:.2f}")
    bar.close()
    write_json_atomic(out / SUMMARY, {**summary.as_dict(), "backend": deployed.backend, "device": device,
                                      "threads": torch.get_num_threads(), "frames": len(reader)})
    return summary
