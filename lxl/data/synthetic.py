"""A deterministic synthetic 4D-radar + camera world, written to disk in the real VoD / TJ4DRadSet layouts.

Nothing can be downloaded on our machines, so this generator is the default dataset: the real readers load
its output unchanged. It aims to be a fair, non-trivial world in which both modalities matter and in which the
premises of the paper's comparison hold (image depth is ambiguous, radar alone does not tell the classes apart,
3-D occupancy is not the BEV occupancy stretched over a height profile); docs/synthetic.md has the knobs' table,
the on-disk additions and the measured cost. Every knob lives in ``conf/dataset/base/synth.yaml`` (the
``dataset.synth`` block; :class:`SynthConfig` takes the same keys):

* **Sequences**: the frames come in clips of ``sequence_frames`` consecutive frames ``frame_interval`` seconds
  apart, VoD-like: the ego drives along the road at a constant speed, objects persist and move at constant
  velocity across the frames of a clip, the ``pose`` files (VoD) follow the ego, each frame's tags hold its
  ``"sequence"`` id, and the train / val split is by whole clip. A VoD label's ``truncated`` column holds the
  object's track id within its clip (as VoD's tracking release does; a cyclist's ``rider`` box has 1000 + the
  cyclist's id); TJ4DRadSet labels keep their 0/1 truncation.
* **Scene**: a road with sidewalks, building facades, poles and trees; cars, pedestrians and cyclists (plus
  trucks in the TJ4D format, parked bicycles and cyclists' ``rider`` boxes in the VoD format, as VoD annotates
  them) with sizes spread by ``size_spread`` (coefficient of variation of l, w and h within a class), yaws and
  speeds at 2-50 m (VoD) / 2-70 m (TJ4D), non-overlapping over the whole clip, mostly inside the camera view.
  With ``class_lateral_positions: false`` every class shares one lateral law (anywhere on the road or the
  sidewalks), so position does not give the class away. Beyond a break point the road rises or falls
  (``road_grade``): objects stand on it, facades and the radar's ground returns follow it. **Elevated
  structures** (sign boards, canopies on facades, bridges over the road) are drawn and return radar points well
  above the ground. **Image-only distractors**: posters (on facades) and statues (on sidewalks) of people, drawn
  like pedestrians, labelled ``human_depiction`` in VoD as VoD does (TJ4D: drawn, not labelled), static, with weak
  (statues) or no (posters) radar returns. Objects are annotated as the datasets do: within the annotated range,
  in front of the camera and at least partly inside its view.
* **Camera**: rendered with OpenCV in perspective from the frame's calibration (the real VoD / TJ4DRadSet
  calibration, intrinsics scaled to the output size) turned by a per-frame pitch / roll jitter
  (``pitch_jitter``, ``roll_jitter``) that the calibration file does not record: sky, ground, lane marks,
  facades, shaded multi-part objects with class-specific appearance, painter's-order occlusion (recorded in the
  ``occluded`` column), lighting ``dark`` / ``standard`` / ``shiny`` (over-exposed) recorded as the frame tag
  ``lighting``, sensor noise. Label 2-D boxes are the 3-D boxes projected with the recorded calibration.
* **Dense depth** (a folder real datasets do not have): ``depth_2/<frame>.png`` next to ``image_2``, the
  renderer's true camera-z depth of what is drawn at each pixel (ground, facades, objects, structures; painter's
  order, like the image; 0 = sky or beyond 255.99 m), KITTI depth-completion encoding (uint16 PNG, metres x 256)
  at the image size divided by ``depth_downsample``: depth pixel ``(i, j)`` is the depth along the ray through
  image pixel ``(f*j + (f-1)/2, f*i + (f-1)/2)`` (pixel-centre coordinates, ``f = depth_downsample``), the centre
  of its f x f block. The reader loads it as ``Sample.depth_map`` on request (``depth_maps=True``).
* **4D radar**: points on the surfaces of objects that face the radar, fewer with range and per class (metal
  cars and trucks reflect more than cyclists, and cyclists more than pedestrians), shadowed by nearer objects;
  small range/azimuth noise and large elevation noise; RCS from class means pulled together by
  ``rcs_separation`` plus a per-object offset (``rcs_object_sd``), so that the classes' RCS overlap; ``v_r`` from
  object and ego motion and ``v_r_compensated`` from object motion alone (plus micro-Doppler on people); five
  scans accumulated in the current frame with ``time`` 0, -1, ..., -4 (objects move between scans); facade, pole
  and random clutter, moving clutter clusters outside every box (``moving_clutter_*``: nonzero compensated
  Doppler), returns from the elevated structures, and multipath ghosts.

Determinism: clip ``s`` (frames ``s * sequence_frames`` ...) is drawn from ``numpy.random.default_rng([seed, 1,
s])`` alone (its world, the ego speed and every frame's camera jitter, always for the full ``sequence_frames``),
and frame ``k`` of it is rendered from the clip and ``default_rng([seed, 2, s, k])`` alone. The same seed and
knobs give identical bytes whatever the worker count or the order the frames are generated in, a dataset with more
frames starts with the same frames, and an interrupted run resumes where it stopped.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import multiprocessing
import os
import stat
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from lxl.data.kitti import format_label_line
from lxl.data.readers import DEPTH_FOLDER, DEPTH_SCALE
from lxl.errors import ConfigError, ForeignFolderError
from lxl.geometry import (
    box_corners,
    boxes_to_image_2d,
    observation_angle,
    points_in_boxes,
    radar_to_camera_boxes,
)
from lxl.io import write_bytes_atomic

# Real calibrations (VoD devkit example frame 00549, radar -> camera; TJ4DRadSet sample frame 070070).
VOD_NATIVE_SIZE = (1936, 1216)
VOD_P2 = np.array([[1495.468642, 0.0, 961.272442, 0.0], [0.0, 1495.468642, 624.89592, 0.0], [0.0, 0.0, 1.0, 0.0]])
VOD_CAM_T_RADAR = np.array([
    [-0.013857, -0.9997468, 0.01772762, 0.05283124],
    [0.10934269, -0.01913807, -0.99381983, 0.98100483],
    [0.99390751, -0.01183297, 0.1095802, 1.44445002],
    [0.0, 0.0, 0.0, 1.0],
])
#: the annotated range (m) of each dataset: objects are placed and labelled within it (the ``max_range`` knob's value
#: where a config does not give one)
DEFAULT_RANGE = {"vod": 50.0, "tj4d": 70.0}
TJ4D_NATIVE_SIZE = (1280, 960)  # assumed, see lxl.data.readers.TJ4D
TJ4D_P2 = np.array([[1110.42, 0.0, 625.197, 0.0], [0.0, 1110.32, 462.072, 0.0], [0.0, 0.0, 1.0, 0.0]])
TJ4D_CAM_T_RADAR = np.array([
    [0.01307991, -0.9998881, -0.00723589, 0.00368563],
    [-0.0598935, 0.00644008, -0.998184, 1.3341627],
    [0.9981189, 0.01348954, -0.0598025, 2.8750224],
    [0.0, 0.0, 0.0, 1.0],
])

SCAN_DT = 0.077  # s between radar scans (VoD's radar runs at ~13 Hz)
N_SCANS = 5
_CLIP_STREAM, _FRAME_STREAM = 1, 2  # default_rng([seed, 1, s]) draws clip s, default_rng([seed, 2, s, k]) frame k
_GLARE_STREAM = 3  # default_rng([seed, 3, s]): clip s's sun (its own stream: the glare knob changes only images)


@dataclass(frozen=True)
class ClassModel:
    """Mean size (l, w, h), speed, radar return and appearance of one class (sizes spread by ``size_spread``)."""

    lwh_mean: tuple[float, float, float]
    p_moving: float
    speed: tuple[float, float]
    radar_amp: float  # expected points per scan at close range
    radar_r0: float  # range (m) at which the expected count halves
    rcs: tuple[float, float]  # dBsm mean (before rcs_separation), per-point std
    micro_doppler: float  # extra v_r noise std (m/s)
    weight: float  # sampling weight per frame


CLASSES: dict[str, ClassModel] = {
    "Car": ClassModel((4.25, 1.80, 1.55), 0.55, (2.0, 12.0), 11.0, 13.0, (9.0, 5.0), 0.05, 0.42),
    "Pedestrian": ClassModel((0.65, 0.60, 1.72), 0.7, (0.5, 1.8), 3.0, 10.0, (-6.0, 4.0), 0.5, 0.30),
    "Cyclist": ClassModel((1.85, 0.70, 1.70), 0.9, (2.0, 7.0), 5.0, 11.0, (-1.0, 4.0), 0.4, 0.28),
    "Truck": ClassModel((8.50, 2.45, 3.10), 0.5, (2.0, 10.0), 18.0, 15.0, (15.0, 5.0), 0.05, 0.12),
}
BICYCLE = ClassModel((1.75, 0.60, 1.10), 0.0, (0.0, 0.0), 1.5, 9.0, (-4.0, 4.0), 0.0, 0.0)
# posters and statues of people: a pedestrian's looks; radar amplitude scaled by human_depiction_radar
HUMAN_DEPICTION = ClassModel((0.65, 0.60, 1.72), 0.0, (0.0, 0.0), 3.0, 10.0, (-8.0, 4.0), 0.0, 0.0)
_RCS_CENTRE = float(np.mean([m.rcs[0] for m in CLASSES.values()]))  # what rcs_separation pulls the means towards
HUMAN_DEPICTION_NAME = "human_depiction"  # the VoD class
RIDER_ID_OFFSET = 1000  # a rider box's track id: the cyclist's + this

_SHARED = "conf/dataset/base/synth.yaml"


@functools.lru_cache(maxsize=1)
def _world_defaults() -> dict:
    """The knobs of ``conf/dataset/base/synth.yaml`` (``$LXL_CONF_DIR`` honoured): where the values live."""
    from omegaconf import OmegaConf

    from lxl.api import config_dir

    path = config_dir() / "dataset" / "base" / "synth.yaml"
    return OmegaConf.to_container(OmegaConf.load(path), resolve=True)


@dataclass(frozen=True)
class SynthConfig:
    """Everything that defines one generated dataset (all of it written to ``synth_manifest.json``).

    ``frames``, ``seed``, ``format`` and ``image_size`` say what to generate; the world's knobs are the keys of
    ``conf/dataset/base/synth.yaml``, where each is explained and where their values live: a knob left ``None``
    takes its value from there (so ``SynthConfig(frames=3, seed=1)`` is the configured world), one given here
    overrides it. :meth:`from_node` builds one from a composed ``dataset.synth`` block (``lxl-train``'s and
    ``lxl-data synth``'s path, command-line overrides included). ``image_size`` defaults to a small 484x304 for
    tests and previews; the dataset configs always give theirs (the real camera sizes).

    Raises:
        ConfigError: a knob out of its range (one line naming ``synth.<key>``), e.g. an image size that is not a
            multiple of ``depth_downsample``.
    """

    frames: int
    seed: int
    format: str = "vod"
    image_size: tuple[int, int] = (484, 304)
    val_fraction: float | None = None
    jpeg_quality: int | None = None
    depth_downsample: int | None = None
    sequence_frames: int | None = None
    frame_interval: float | None = None
    pitch_jitter: float | None = None
    roll_jitter: float | None = None
    road_grade: float | None = None
    grade_break: tuple[float, float] | None = None
    size_spread: float | None = None
    class_lateral_positions: bool | None = None
    rcs_separation: float | None = None
    rcs_object_sd: float | None = None
    moving_clutter_clusters: float | None = None
    moving_clutter_points: float | None = None
    moving_clutter_speed: float | None = None
    signs: float | None = None
    canopies: float | None = None
    bridge_prob: float | None = None
    human_depictions: float | None = None
    human_depiction_radar: float | None = None
    glare: float | None = None
    max_range: float | None = None  # m: None = the dataset's annotated range (VoD 50, TJ4D 70)
    version: int = 3  # bump when the generator's output changes

    def __post_init__(self) -> None:
        if self.max_range is None:
            object.__setattr__(self, "max_range", DEFAULT_RANGE.get(self.format, 50.0))  # unknown format: below
        missing = [k for k in KNOBS if getattr(self, k) is None]
        if missing:
            defaults = _world_defaults()
            for k in missing:
                if k not in defaults:
                    raise ConfigError(f"synth.{k}", f"a value in {_SHARED}", "nothing")
                object.__setattr__(self, k, defaults[k])
        for k, kind in _KNOB_TYPES.items():
            v = getattr(self, k)
            try:
                v = tuple(kind(x) for x in v) if k in ("image_size", "grade_break") else kind(v)
            except (TypeError, ValueError):
                raise ConfigError(f"synth.{k}", f"a {kind.__name__}", v) from None
            object.__setattr__(self, k, v)
        self._validate()

    def _validate(self) -> None:
        def need(ok: bool, key: str, expected: str) -> None:
            if not ok:
                raise ConfigError(f"synth.{key}", expected, getattr(self, key))

        need(self.format in ("vod", "tj4d"), "format", "'vod' or 'tj4d'")
        need(self.frames >= 1, "frames", "at least 1")
        need(len(self.image_size) == 2 and min(self.image_size) >= 32, "image_size", "(W, H), each at least 32")
        need(self.depth_downsample >= 1, "depth_downsample", "at least 1")
        f = self.depth_downsample
        need(self.image_size[0] % f == 0 and self.image_size[1] % f == 0, "image_size",
             f"a multiple of depth_downsample = {f} in W and H")
        need(0.0 <= self.val_fraction < 1.0, "val_fraction", "in [0, 1)")
        need(1 <= self.jpeg_quality <= 100, "jpeg_quality", "in [1, 100]")
        need(self.sequence_frames >= 1, "sequence_frames", "at least 1")
        need(self.frame_interval > 0, "frame_interval", "> 0 seconds")
        for k in ("pitch_jitter", "roll_jitter"):
            need(0.0 <= getattr(self, k) <= 10.0, k, "in [0, 10] degrees")
        need(0.0 <= self.road_grade <= 0.3, "road_grade", "in [0, 0.3]")
        a, b = self.grade_break if len(self.grade_break) == 2 else (1.0, 0.0)
        need(0.0 <= a <= b, "grade_break", "[a, b] with 0 <= a <= b metres")
        need(0.0 <= self.size_spread <= 0.5, "size_spread", "in [0, 0.5]")
        need(0.0 <= self.rcs_separation <= 1.0, "rcs_separation", "in [0, 1]")
        for k in ("rcs_object_sd", "moving_clutter_clusters", "moving_clutter_points", "signs", "canopies",
                  "human_depictions", "human_depiction_radar"):
            need(getattr(self, k) >= 0.0, k, ">= 0")
        need(self.moving_clutter_speed >= 0.3, "moving_clutter_speed", ">= 0.3 m/s")
        need(0.0 <= self.bridge_prob <= 1.0, "bridge_prob", "in [0, 1]")
        need(10.0 <= self.max_range <= 150.0, "max_range", "in [10, 150] metres")
        need(0.0 <= self.glare <= 1.0, "glare", "in [0, 1]")

    @classmethod
    def from_node(cls, node: Mapping, format: str) -> SynthConfig:
        """From a composed ``dataset.synth`` block (a DictConfig or a dict): every key of it, nothing else.

        Raises:
            ConfigError: a key the generator does not take, or one it needs missing.
        """
        try:
            from omegaconf import DictConfig, OmegaConf

            d = OmegaConf.to_container(node, resolve=True) if isinstance(node, DictConfig) else dict(node)
        except ImportError:  # pragma: no cover - omegaconf is a dependency
            d = dict(node)
        keys = {f.name for f in dataclasses.fields(cls)} - {"format", "version"}
        for k in sorted(set(d) - keys):
            raise ConfigError(f"dataset.synth.{k}", f"one of {sorted(keys)}", "an unknown key")
        for k in sorted(keys - set(d) - {"max_range"}):  # max_range: the format's range where not given
            raise ConfigError(f"dataset.synth.{k}", "a value (see conf/dataset/base/synth.yaml)", "nothing")
        return cls(format=format, **d)

    @property
    def native_size(self) -> tuple[int, int]:
        return VOD_NATIVE_SIZE if self.format == "vod" else TJ4D_NATIVE_SIZE

    @property
    def id_digits(self) -> int:
        return 5 if self.format == "vod" else 6

    @property
    def sequences(self) -> int:
        """Number of clips (the last may be shorter than ``sequence_frames``)."""
        return -(-self.frames // self.sequence_frames)

    def sequence_of(self, index: int) -> tuple[int, int]:
        """(clip, frame within the clip) of frame ``index``."""
        return divmod(index, self.sequence_frames)

    def calibration(self) -> tuple[np.ndarray, np.ndarray]:
        """(img_T_cam (3, 4), cam_T_radar (4, 4)) with the intrinsics scaled to ``image_size``: what the
        calibration files record (the rendered camera also turns by the frame's jitter)."""
        p2 = (VOD_P2 if self.format == "vod" else TJ4D_P2).copy()
        w, h = self.image_size
        nw, nh = self.native_size
        p2[0] *= w / nw
        p2[1] *= h / nh
        return p2, (VOD_CAM_T_RADAR if self.format == "vod" else TJ4D_CAM_T_RADAR).copy()


#: the world's knobs: the fields a None value of which comes from conf/dataset/base/synth.yaml (``max_range``'s
#: from the format: it differs between the datasets, so dataset/vod_synth.yaml and tj4d_synth.yaml give it)
KNOBS: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(SynthConfig)
                               if f.default is None and f.name != "max_range")
_KNOB_TYPES = {"frames": int, "seed": int, "format": str, "image_size": int, "jpeg_quality": int,
               "depth_downsample": int, "sequence_frames": int, "class_lateral_positions": bool,
               "grade_break": float, "version": int}
_KNOB_TYPES.update({k: float for k in KNOBS if k not in _KNOB_TYPES})
_KNOB_TYPES["max_range"] = float


def split_ids(cfg: SynthConfig) -> tuple[list[str], list[str]]:
    """(train, val) frame ids: by whole clip, the last ``round(sequences * val_fraction)`` clips (at least one,
    never all) in val. A dataset of a single clip (fewer frames than ``sequence_frames + 1``, tests only) cannot
    be split by clip: its last ``round(frames * val_fraction)`` frames (at least the last one) are val, and with
    fewer than two frames that frame is in both splits."""
    ids = [str(i).zfill(cfg.id_digits) for i in range(cfg.frames)]
    n_seq = cfg.sequences
    if n_seq >= 2:
        n_val = min(max(int(round(n_seq * cfg.val_fraction)), 1), n_seq - 1)
        cut = (n_seq - n_val) * cfg.sequence_frames
        return ids[:cut], ids[cut:]
    n_val = int(round(cfg.frames * cfg.val_fraction)) if cfg.frames > 1 else 0
    return ids[:cfg.frames - n_val], ids[cfg.frames - n_val:] or ids[-1:]


# ------------------------------------------------------------------------------------------------ world ---


@dataclass
class Track:
    """An object of a clip in the clip's odometry frame (x along the road from the ego's first position)."""

    name: str
    model: ClassModel
    xy: np.ndarray  # (2,) position at the clip's first frame
    velocity: np.ndarray  # (2,) m/s
    lwh: np.ndarray  # (3,)
    yaw: float
    colour: tuple[int, int, int]
    colour2: tuple[int, int, int]
    track_id: int
    label: bool  # annotated in this format
    style: str = ""  # "poster" / "statue" for human depictions
    lift: float = 0.0  # bottom above the ground (posters hang on walls)
    radar_scale: float = 1.0
    rcs_offset: float = 0.0


@dataclass
class Part:
    """A static cuboid of a structure (sign, canopy, bridge and their supports), odometry frame."""

    box: np.ndarray  # (7,) x, y, unused z, l, w, h, yaw
    lift: float  # bottom above the ground under its centre
    colour: tuple[int, int, int]
    radar_amp: float  # expected points per scan at close range
    rcs: float  # dBsm mean


@dataclass
class Clip:
    index: int
    ground_z: float
    road_half: float
    walk: float
    ego_speed: float
    lighting: str
    grade: float
    break_x: float  # odometry x where the grade starts
    dt: float
    tracks: list
    poles: np.ndarray  # (M, 3) x, y, radius
    buildings: list  # (side, x0, x1, height, colour)
    parts: list
    jitter: np.ndarray  # (sequence_frames, 2) pitch, roll in degrees

    def ego_x(self, k: int) -> float:
        return self.ego_speed * self.dt * k


@dataclass
class SceneObject:
    name: str
    box: np.ndarray  # (7,) radar frame, gravity centre
    velocity: np.ndarray  # (2,) m/s in the radar frame
    model: ClassModel
    colour: tuple[int, int, int]
    colour2: tuple[int, int, int]
    label: bool = True  # annotated (inside the annotated area)
    occluded: int = 0
    extra_labels: list = field(default_factory=list)  # (name, box, track id), e.g. the rider box of a cyclist
    track_id: int = 0
    style: str = ""
    radar_scale: float = 1.0
    rcs_offset: float = 0.0


@dataclass
class Scene:
    """One frame of a clip in that frame's radar coordinates."""

    ground_z: float
    grade: float
    break_x: float  # radar-frame x where the grade starts
    road_half: float
    walk: float
    ego_speed: float
    lighting: str
    objects: list
    poles: np.ndarray  # (M, 3) x, y, radius
    buildings: list  # (side, x0, x1, height, colour)
    parts: list  # (box (7,) radar frame, colour, radar amplitude, rcs)
    pitch: float = 0.0  # degrees, the rendered camera's (not in the calibration)
    roll: float = 0.0
    lane_phase: float = 0.0  # where the dashed centre line starts (it moves with the ego)

    def ground(self, x):
        """Ground height under radar-frame x (flat, then the grade beyond the break)."""
        return self.ground_z + self.grade * np.maximum(np.asarray(x, dtype=np.float64) - self.break_x, 0.0)


_TRUNC_SD = 0.8796  # standard deviation of a standard normal truncated to [-2, 2]


def _truncnorm(rng: np.random.Generator, n: int) -> np.ndarray:
    z = rng.standard_normal(n)
    while np.any(np.abs(z) > 2):
        bad = np.abs(z) > 2
        z[bad] = rng.standard_normal(int(bad.sum()))
    return z


def _sample_lwh(rng: np.random.Generator, mean, spread: float) -> np.ndarray:
    """l, w, h = mean * exp(g): g a scale common to the three (80 % of the variance) plus one per dimension,
    truncated at 2 sigma, with the log-normal's coefficient of variation ``spread``."""
    zc, zd = _truncnorm(rng, 1)[0], _truncnorm(rng, 3)
    s = np.sqrt(np.log1p(spread ** 2)) / _TRUNC_SD
    return np.asarray(mean, dtype=np.float64) * np.exp(s * (np.sqrt(0.8) * zc + np.sqrt(0.2) * zd))


def _colour(rng, lo, hi) -> tuple[int, int, int]:
    return tuple(int(c) for c in rng.integers(lo, hi, 3))


def _rcs_mean(model: ClassModel, cfg: SynthConfig) -> float:
    return _RCS_CENTRE + cfg.rcs_separation * (model.rcs[0] - _RCS_CENTRE)


@functools.lru_cache(maxsize=8)
def _clip(cfg: SynthConfig, s: int) -> Clip:
    """Clip ``s``, drawn from ``default_rng([seed, 1, s])`` alone (always for ``sequence_frames`` frames)."""
    rng = np.random.default_rng([cfg.seed, _CLIP_STREAM, s])
    n_t, dt = cfg.sequence_frames, cfg.frame_interval
    times = np.arange(n_t) * dt
    ground_z = -0.35 + rng.normal(0, 0.05) if cfg.format == "vod" else -1.75 + rng.normal(0, 0.08)
    road_half = rng.uniform(3.5, 7.5)
    walk = rng.uniform(2.0, 4.0)
    lighting = str(rng.choice(["dark", "standard", "shiny"], p=[0.15, 0.6, 0.25]))
    ego_speed = 0.0 if rng.random() < 0.2 else rng.uniform(2.0, 12.0)
    ego = ego_speed * times
    travel = float(ego[-1])
    grade = rng.uniform(-1, 1) * cfg.road_grade
    break_x = travel + rng.uniform(*cfg.grade_break)
    far = cfg.max_range + travel  # objects are placed up to here (the ego drives towards them)
    outer = road_half + walk  # the facades

    buildings = []
    for side in (-1.0, 1.0):
        x = rng.uniform(-12, -4)
        while x < 130 + travel:
            length = rng.uniform(8, 25)
            buildings.append((side, x, x + length, rng.uniform(6, 16), _colour(rng, 60, 200)))
            x += length + rng.uniform(0, 4)

    discs: list[tuple[np.ndarray, np.ndarray, float]] = []  # (x(t), y(t), radius) of what stands on the ground
    overhead: list[tuple[float, float, float, float, float]] = []  # (x0, x1, y0, y1, clearance)
    parts: list[Part] = []

    def add(box, lift, colour, amp, rcs_, footprint=True):
        parts.append(Part(np.asarray(box, dtype=np.float64), lift, colour, amp, rcs_))
        if footprint and lift > 0:
            x, y, _, l, w = box[:5]
            overhead.append((x - l / 2, x + l / 2, y - w / 2, y + w / 2, lift))

    for _ in range(int(rng.poisson(cfg.signs))):  # a sign board on a pole at the kerb, overhanging the road
        side = rng.choice([-1.0, 1.0])
        x = rng.uniform(8, far)
        pole_y = side * (road_half + rng.uniform(0.3, 0.8))
        width, height, lift = rng.uniform(1.0, 2.5), rng.uniform(0.6, 1.4), rng.uniform(2.1, 5.0)
        add([x, pole_y, 0, 0.12, 0.12, lift + height, 0.0], 0.0, (110, 110, 115), 1.0, 5.0)
        colour = [(160, 80, 20), (60, 130, 30), (230, 230, 230), (40, 40, 200)][int(rng.integers(0, 4))]
        add([x - 0.1, pole_y - side * width * 0.35, 0, 0.06, width, height, 0.0], lift, colour, 8.0, 12.0)
        discs.append((np.full(n_t, x), np.full(n_t, pole_y), 0.2))
    for _ in range(int(rng.poisson(cfg.canopies))):  # an awning on a facade over the sidewalk
        side = rng.choice([-1.0, 1.0])
        x0, length = rng.uniform(0, far), rng.uniform(4, 12)
        depth, lift = rng.uniform(1.2, min(2.5, walk - 0.2)), rng.uniform(2.1, 3.0)
        add([x0 + length / 2, side * (outer - depth / 2), 0, length, depth, 0.25, 0.0], lift,
            _colour(rng, 40, 230), 5.0, 3.0)
    if rng.random() < cfg.bridge_prob:  # a bridge deck across the street on two pillars
        x, dx = rng.uniform(15, far), rng.uniform(5, 10)
        thick, lift = rng.uniform(0.8, 1.5), rng.uniform(4.5, 6.0)
        add([x, 0.0, 0, dx, 2 * (outer + 10), thick, 0.0], lift, (150, 150, 145), 25.0, 14.0)
        for side in (-1.0, 1.0):
            add([x, side * (outer - 0.5), 0, 0.8, 0.8, lift, 0.0], 0.0, (140, 140, 138), 4.0, 8.0)
            discs.append((np.full(n_t, x), np.full(n_t, side * (outer - 0.5)), 0.6))

    def free(xs, ys, rad, top) -> bool:
        for a, b, c in discs:
            if np.any((xs - a) ** 2 + (ys - b) ** 2 <= (rad + c + 0.3) ** 2):
                return False
        for x0, x1, y0, y1, clearance in overhead:  # nothing taller than the clearance passes under a structure
            if top + 0.2 > clearance:
                dx = np.maximum(np.maximum(x0 - xs, xs - x1), 0)
                dy = np.maximum(np.maximum(y0 - ys, ys - y1), 0)
                if np.any(np.hypot(dx, dy) <= rad + 0.2):
                    return False
        return True

    def lateral(name: str, w: float) -> float:
        side = rng.choice([-1.0, 1.0])
        if not cfg.class_lateral_positions:  # one law for every class: anywhere on the road or the sidewalks
            return rng.uniform(-1, 1) * max(outer - 0.3 - w / 2, 0.1)
        if name in ("Car", "Truck"):  # on the road
            return rng.uniform(-1, 1) * max(road_half - w / 2 - 0.2, 0.1)
        if name == "Cyclist":  # near the road edge
            return side * rng.uniform(max(road_half - 2.5, 0.0), road_half - 0.4)
        if name == "Pedestrian" and rng.random() < 0.35:  # crossing
            return rng.uniform(-road_half, road_half)
        return side * (road_half + rng.uniform(0.3, walk - 0.3))  # sidewalks

    tracks: list[Track] = []

    def place(name: str, model: ClassModel, label: bool, style: str = "") -> Track | None:
        l, w, h = _sample_lwh(rng, model.lwh_mean, cfg.size_spread)
        rad = 0.5 * np.hypot(l, w)
        for _ in range(30):
            x = rng.uniform(2.0, far)
            y = lateral(name, w)
            along = rng.random() < 0.75 and name not in ("Pedestrian", HUMAN_DEPICTION_NAME)
            yaw = (rng.choice([0.0, np.pi]) + rng.normal(0, 0.15)) if along else rng.uniform(-np.pi, np.pi)
            moving = rng.random() < model.p_moving
            speed = rng.uniform(*model.speed) if moving else 0.0
            vel = speed * np.array([np.cos(yaw), np.sin(yaw)])
            xs, ys = x + vel[0] * times, y + vel[1] * times
            if np.min(np.hypot(xs - ego, ys)) > cfg.max_range or not free(xs, ys, rad, h):
                continue
            discs.append((xs, ys, rad))
            hue, hue2 = _colour(rng, 30, 230), _colour(rng, 20, 200)
            rcs_offset = rng.normal(0, cfg.rcs_object_sd) if cfg.rcs_object_sd > 0 else 0.0
            yaw = float((yaw + np.pi) % (2 * np.pi) - np.pi)
            t = Track(name, model, np.array([x, y]), vel, np.array([l, w, h]), yaw,
                      hue, hue2, len(tracks), label, style, rcs_offset=float(rcs_offset))
            tracks.append(t)
            return t
        return None

    names = [n for n in CLASSES if cfg.format == "tj4d" or n != "Truck"]
    weights = np.array([CLASSES[n].weight for n in names])
    n_obj = int(round(int(rng.integers(3, 13)) * (far - 2.0) / (cfg.max_range - 2.0)))
    for _ in range(n_obj):
        name = str(rng.choice(names, p=weights / weights.sum()))
        place(name, CLASSES[name], True)
    for _ in range(int(rng.poisson(cfg.human_depictions))):
        vod = cfg.format == "vod"
        if rng.random() < 0.5:  # a statue on the sidewalk: stone or bronze, no motion, weak returns
            t = place(HUMAN_DEPICTION_NAME, HUMAN_DEPICTION, vod, "statue")
            if t is not None:
                stone = (150, 150, 150) if rng.random() < 0.5 else (40, 90, 120)
                t.colour = t.colour2 = tuple(int(c + rng.integers(-20, 21)) for c in stone)
                t.radar_scale = cfg.human_depiction_radar
        else:  # a poster of a person on a facade: flat, returns nothing
            side, x0, x1, _, _ = buildings[int(rng.integers(0, len(buildings)))]
            l, _, h = _sample_lwh(rng, HUMAN_DEPICTION.lwh_mean, cfg.size_spread)
            x = rng.uniform(x0 + 0.5, x1 - 0.5)
            lift = rng.uniform(0.0, 0.8)
            hue, hue2 = _colour(rng, 30, 230), _colour(rng, 20, 200)
            if 2.0 < x < far:
                tracks.append(Track(HUMAN_DEPICTION_NAME, HUMAN_DEPICTION, np.array([x, side * (outer - 0.03)]),
                                    np.zeros(2), np.array([l, 0.04, h]), 0.0, hue, hue2, len(tracks), vod, "poster",
                                    lift=float(lift), radar_scale=0.0))
    if cfg.format == "vod":
        for _ in range(int(rng.integers(0, 3))):
            place("bicycle", BICYCLE, True)
    n_poles = int(round(int(rng.integers(3, 9)) * (70 + travel) / 70))
    side = rng.choice([-1.0, 1.0], n_poles)
    poles = np.column_stack([
        rng.uniform(3, 70 + travel, n_poles), side * (road_half + rng.uniform(0.3, walk - 0.3, n_poles)),
        rng.choice([0.08, 0.35], n_poles),  # thin pole or tree trunk
    ])
    keep = [i for i in range(n_poles) if free(np.full(n_t, poles[i, 0]), np.full(n_t, poles[i, 1]), 0.5, 0.0)]
    jitter = np.column_stack([rng.uniform(-1, 1, n_t) * cfg.pitch_jitter, rng.uniform(-1, 1, n_t) * cfg.roll_jitter])
    return Clip(s, ground_z, road_half, walk, ego_speed, lighting, grade, break_x, dt, tracks, poles[keep],
                buildings, parts, jitter)


def _frame_scene(clip: Clip, k: int, cfg: SynthConfig) -> Scene:
    """Frame ``k`` of ``clip`` in that frame's radar coordinates."""
    ex, t = clip.ego_x(k), k * clip.dt
    scene = Scene(clip.ground_z, clip.grade, clip.break_x - ex, clip.road_half, clip.walk, clip.ego_speed,
                  clip.lighting, [], clip.poles - np.array([ex, 0.0, 0.0]),
                  [(s, x0 - ex, x1 - ex, h, c) for s, x0, x1, h, c in clip.buildings], [],
                  float(clip.jitter[k, 0]), float(clip.jitter[k, 1]), float(ex % 6.0))
    for tr in clip.tracks:
        xy = tr.xy + tr.velocity * t - np.array([ex, 0.0])
        l, w, h = tr.lwh
        box = np.array([xy[0], xy[1], float(scene.ground(xy[0])) + tr.lift + h / 2, l, w, h, tr.yaw])
        o = SceneObject(tr.name, box, tr.velocity.copy(), tr.model, tr.colour, tr.colour2, tr.label,
                        track_id=tr.track_id, style=tr.style, radar_scale=tr.radar_scale, rcs_offset=tr.rcs_offset)
        if tr.name == "Cyclist" and cfg.format == "vod":
            # VoD annotates the person on a bicycle separately as 'rider' (a box over the upper body).
            rh = h * 0.92
            rider = np.array([box[0], box[1], box[2] - h / 2 + 0.25 + rh / 2, 0.8, w * 0.95, rh, tr.yaw])
            o.extra_labels.append(("rider", rider, tr.track_id + RIDER_ID_OFFSET))
        scene.objects.append(o)
    for p in clip.parts:
        box = p.box.copy()
        box[0] -= ex
        box[2] = float(scene.ground(box[0])) + p.lift + box[5] / 2
        scene.parts.append((box, p.colour, p.radar_amp, p.rcs))
    return scene


# ---------------------------------------------------------------------------------------------- camera ---


_LIGHT = np.array([0.35, 0.45, 0.82]) / np.linalg.norm([0.35, 0.45, 0.82])
_NEAR = 0.3  # m: polygons are clipped to camera z >= this
_GUARD = 1.0  # polygons are clipped to the image grown by this fraction on every side (OpenCV's fixed point)


_FACES = np.array([(0, 1, 2, 3), (4, 5, 6, 7), (0, 3, 7, 4), (1, 2, 6, 5), (0, 1, 5, 4), (3, 2, 6, 7)])


def _cuboid_faces(box: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """(corners (4, 3), outward normal (3,)) of the 6 faces of a radar box."""
    q = box_corners(box[None])[0][_FACES]  # (6, 4, 3)
    n = np.cross(q[:, 1] - q[:, 0], q[:, 2] - q[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-12
    n *= np.where(np.einsum("ij,ij->i", n, q.mean(1) - box[:3]) < 0, -1.0, 1.0)[:, None]
    return list(zip(q, n))


def _clip_polygon(poly: np.ndarray, normal: np.ndarray, offset: float) -> np.ndarray:
    """Sutherland-Hodgman: the part of the convex polygon (n, d) where ``poly @ normal + offset >= 0``."""
    s = poly @ normal + offset
    if np.all(s >= 0):
        return poly
    out = []
    n = len(poly)
    for i in range(n):
        a, b, sa, sb = poly[i], poly[(i + 1) % n], s[i], s[(i + 1) % n]
        if sa >= 0:
            out.append(a)
        if (sa >= 0) != (sb >= 0):
            out.append(a + (b - a) * (sa / (sa - sb)))
    return np.asarray(out) if len(out) >= 3 else np.zeros((0, poly.shape[1]))


def jittered_camera(cam_T_radar: np.ndarray, pitch_deg: float, roll_deg: float) -> np.ndarray:
    """The rendered camera: ``cam_T_radar`` turned about its own centre by pitch (about the camera x axis) then
    roll (about the optical axis)."""
    p, r = np.radians(pitch_deg), np.radians(roll_deg)
    rx = np.array([[1, 0, 0], [0, np.cos(p), -np.sin(p)], [0, np.sin(p), np.cos(p)]])
    rz = np.array([[np.cos(r), -np.sin(r), 0], [np.sin(r), np.cos(r), 0], [0, 0, 1]])
    turn = np.eye(4)
    turn[:3, :3] = rz @ rx
    return turn @ cam_T_radar


class _Canvas:
    """Draws radar-frame geometry into an image, an object-id buffer and a depth map through a camera."""

    def __init__(self, image: np.ndarray | None, img_T_cam: np.ndarray, cam_T_radar: np.ndarray,
                 size: tuple[int, int], depth_downsample: int = 0) -> None:
        self.image = image  # None: only masks / ids are drawn
        w, h = size
        self.size = size
        self.ids = np.zeros((h, w), np.uint16) if image is not None else None  # the main canvas's only
        self.p2, self.t = img_T_cam, cam_T_radar
        self.cam_pos = np.linalg.inv(cam_T_radar)[:3, 3]
        self.lights: list[tuple[np.ndarray, tuple]] = []  # emitters, drawn after the exposure is applied
        self.f = depth_downsample
        self.depth = np.zeros((h // depth_downsample, w // depth_downsample), np.float32) if depth_downsample else None
        self.k_inv = np.linalg.inv(img_T_cam[:, :3])
        gw, gh = _GUARD * w, _GUARD * h
        self._gw, self._gh, self._gx, self._gy = gw, gh, w + gw, h + gh
        self._guard = [(np.array([1.0, 0.0]), gw), (np.array([-1.0, 0.0]), w + gw),
                       (np.array([0.0, 1.0]), gh), (np.array([0.0, -1.0]), h + gh)]

    def poly(self, pts: np.ndarray, colour, obj_id: int = 0, mask: np.ndarray | None = None, ids: bool = True,
             depth: bool = True) -> None:
        """Fill a planar convex polygon (n, 3) in the radar frame: the image (anti-aliased), the id buffer
        (``obj_id``, 0 for an occluder; ``ids=False`` for the background), ``mask``, and the depth map (the
        polygon's plane, exact per depth pixel; ``depth=False`` for what lies on an already drawn plane)."""
        cam = pts @ self.t[:3, :3].T + self.t[:3, 3]
        if cam[:, 2].min() < _NEAR:
            cam = _clip_polygon(cam, np.array([0.0, 0.0, 1.0]), -_NEAR)
            if not len(cam):
                return
        uvw = cam @ self.p2[:, :3].T + self.p2[:, 3]
        uv = uvw[:, :2] / uvw[:, 2:3]
        lo, hi = uv.min(0), uv.max(0)
        if lo[0] < -self._gw or lo[1] < -self._gh or hi[0] > self._gx or hi[1] > self._gy:
            for nrm, off in self._guard:
                uv = _clip_polygon(uv, nrm, off)
                if not len(uv):
                    return
        q = np.round(uv * 16).astype(np.int32)  # 4 fractional bits for sub-pixel accuracy
        if self.image is not None:
            cv2.fillConvexPoly(self.image, q, colour, lineType=cv2.LINE_AA, shift=4)
        if ids and self.ids is not None:
            cv2.fillConvexPoly(self.ids, q, obj_id, shift=4)
        if mask is not None:
            cv2.fillConvexPoly(mask, q, 1, shift=4)
        if depth and self.depth is not None:
            self._depth(cam, uv)

    def _depth(self, cam: np.ndarray, uv: np.ndarray) -> None:
        """Write the polygon's depth into the depth pixels whose centre ray passes through it (``cam``: its
        vertices in camera coordinates, ``uv``: their pixels, clipped alike)."""
        f = self.f
        lo = (uv - (f - 1) / 2) / f  # depth-map pixel coordinates
        hh, ww = self.depth.shape
        x0, x1 = max(int(np.ceil(lo[:, 0].min())), 0), min(int(np.floor(lo[:, 0].max())), ww - 1)
        y0, y1 = max(int(np.ceil(lo[:, 1].min())), 0), min(int(np.floor(lo[:, 1].max())), hh - 1)
        if x0 > x1 or y0 > y1:
            return
        e = np.roll(lo, -1, axis=0) - lo
        area = float(np.sum(lo[:, 0] * np.roll(lo[:, 1], -1) - np.roll(lo[:, 0], -1) * lo[:, 1]))
        if abs(area) < 1e-9:  # edge-on
            return
        xs, ys = np.arange(x0, x1 + 1, dtype=np.float64), np.arange(y0, y1 + 1, dtype=np.float64)
        inside = np.ones((len(ys), len(xs)), bool)
        for (ax, ay), (ex, ey) in zip(lo, e):  # the pixel centre on the inner side of every edge
            inside &= (ex * (ys[:, None] - ay) - ey * (xs[None, :] - ax)) * np.sign(area) >= -1e-9
        if not inside.any():
            return
        nrm = np.cross(cam, np.roll(cam, -1, axis=0)).sum(0)  # Newell's normal of the (planar) polygon
        coef = nrm @ self.k_inv  # nrm . (K^-1 [u, v, 1]) = coef . [u, v, 1]
        den = (coef[0] * (f * xs + (f - 1) / 2))[None, :] + (coef[1] * (f * ys + (f - 1) / 2) + coef[2])[:, None]
        with np.errstate(divide="ignore", invalid="ignore"):
            z = np.divide(float(nrm @ cam.mean(0)), den, out=den)
        # inside a convex planar polygon the depth lies between its vertices' (guards rounding at grazing angles)
        np.minimum(z, cam[:, 2].max(), out=z)
        np.maximum(z, cam[:, 2].min(), out=z)
        np.copyto(self.depth[y0:y1 + 1, x0:x1 + 1], z, where=inside)

    def cuboid(self, box: np.ndarray, colour, obj_id: int = 0, mask=None, top_colour=None) -> None:
        faces = _cuboid_faces(box)
        visible = [(q, n) for q, n in faces if np.dot(n, q.mean(0) - self.cam_pos) < 0]
        visible.sort(key=lambda f: -np.linalg.norm(f[0].mean(0) - self.cam_pos))
        for q, n in visible:
            shade = 0.45 + 0.55 * max(0.0, float(np.dot(n, _LIGHT)))
            base = top_colour if (top_colour is not None and n[2] > 0.9) else colour
            self.poly(q, tuple(float(c) * shade for c in base), obj_id, mask)

    def wheel(self, centre: np.ndarray, yaw: float, radius: float, colour, obj_id=0, mask=None,
              light: bool = False) -> None:
        """A disc in the vertical plane through ``centre`` along heading ``yaw``."""
        t = np.linspace(0, 2 * np.pi, 20, endpoint=False)
        d = np.array([np.cos(yaw), np.sin(yaw), 0.0])
        pts = centre + radius * (np.cos(t)[:, None] * d + np.sin(t)[:, None] * np.array([0, 0, 1.0]))
        if light:
            self.lights.append((pts, colour))
        else:
            self.poly(pts, colour, obj_id, mask)


def _part(box: np.ndarray, f_along: float, f_len: float, f_z0: float, f_z1: float, f_w: float = 1.0) -> np.ndarray:
    """A sub-box of ``box``: offset ``f_along`` * l along the heading, length ``f_len`` * l, heights f_z0..f_z1."""
    x, y, z, l, w, h, yaw = box
    bottom = z - h / 2
    cx = x + f_along * l * np.cos(yaw)
    cy = y + f_along * l * np.sin(yaw)
    return np.array([cx, cy, bottom + h * (f_z0 + f_z1) / 2, l * f_len, w * f_w, h * (f_z1 - f_z0), yaw])


_SKIN = (120, 160, 205)  # BGR


def _draw_object(cv: _Canvas, o: SceneObject, obj_id: int, mask=None, lighting: str = "standard") -> None:
    b = o.box
    x, y, z, l, w, h, yaw = b
    bottom = z - h / 2
    fwd = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    side = np.array([-np.sin(yaw), np.cos(yaw), 0.0])
    if o.name in ("Car", "Truck"):
        near = 0.5 if np.dot(side, cv.cam_pos - b[:3]) > 0 else -0.5

        def wheels(s_w):
            for s_al in (0.32, -0.32):
                c = np.array([x, y, bottom + 0.33]) + s_al * l * fwd + s_w * w * side
                cv.wheel(c, yaw, 0.33, (20, 20, 20), obj_id, mask)

        wheels(-near)  # the far side's wheels show only below the body
        if o.name == "Car":
            cv.cuboid(_part(b, 0.0, 1.0, 0.12, 0.6), o.colour, obj_id, mask)
            cv.cuboid(_part(b, -0.06, 0.5, 0.6, 1.0, 0.9), (75, 70, 70), obj_id, mask, top_colour=o.colour)
        else:
            cv.cuboid(_part(b, -0.12, 0.76, 0.15, 1.0), (200, 200, 205), obj_id, mask)  # cargo box
            cv.cuboid(_part(b, 0.38, 0.24, 0.12, 0.72), o.colour, obj_id, mask)  # cab
        wheels(near)
        if lighting == "dark":  # head and tail lights: the cue a camera keeps at night
            for s_w in (0.38, -0.38):
                for s_al, col in ((0.5, (200, 255, 255)), (-0.5, (40, 40, 255))):
                    c = np.array([x, y, bottom + 0.6]) + s_al * l * fwd + s_w * w * side
                    if np.dot(np.sign(s_al) * fwd, cv.cam_pos - c) > 0:  # only the lights facing the camera
                        cv.wheel(c, yaw + np.pi / 2, 0.12, col, light=mask is None)
    elif o.name in ("Pedestrian", HUMAN_DEPICTION_NAME):  # a statue is all stone, a poster a flat person
        head = o.colour if o.style == "statue" else _SKIN
        cv.cuboid(_part(b, 0.0, 0.55, 0.0, 0.48, 0.55 if o.style != "poster" else 1.0), o.colour2, obj_id, mask)
        cv.cuboid(_part(b, 0.0, 0.75, 0.48, 0.86), o.colour, obj_id, mask)  # torso
        cv.cuboid(_part(b, 0.0, 0.4, 0.86, 1.0, 0.4 if o.style != "poster" else 1.0), head, obj_id, mask)
    else:  # Cyclist, bicycle
        for s_al in (0.33, -0.33):
            c = np.array([x, y, bottom + 0.34]) + s_al * l * fwd
            cv.wheel(c, yaw, 0.34, (25, 25, 25), obj_id, mask)
        cv.cuboid(_part(b, 0.0, 0.7, 0.3, 0.55 if o.name == "Cyclist" else 0.85, 0.2), (90, 90, 100), obj_id, mask)
        if o.name == "Cyclist":
            cv.cuboid(_part(b, -0.05, 0.3, 0.35, 0.62, 0.8), o.colour2, obj_id, mask)  # legs
            cv.cuboid(_part(b, 0.0, 0.35, 0.62, 0.88, 0.85), o.colour, obj_id, mask)  # torso
            cv.cuboid(_part(b, 0.02, 0.2, 0.88, 1.0, 0.45), _SKIN, obj_id, mask)  # head


def _ground_quads(scene: Scene, x0: float, x1: float, y0: float, y1: float) -> list[np.ndarray]:
    """Planar quads of the ground between x0..x1 and y0..y1, far part first (split at the grade break)."""
    cuts = [x0, x1] if not (x0 < scene.break_x < x1) else [x0, scene.break_x, x1]
    out = []
    for a, b in zip(cuts[:-1], cuts[1:]):
        ga, gb = float(scene.ground(a)), float(scene.ground(b))
        out.append(np.array([[a, y0, ga], [b, y0, gb], [b, y1, gb], [a, y1, ga]]))
    return out[::-1]


def _facade_quads(scene: Scene, x0: float, x1: float, y: float, height: float) -> list[np.ndarray]:
    """Planar quads of a facade standing on the ground from x0 to x1 (split at the grade break)."""
    cuts = [x0, x1] if not (x0 < scene.break_x < x1) else [x0, scene.break_x, x1]
    out = []
    for a, b in zip(cuts[:-1], cuts[1:]):
        ga, gb = float(scene.ground(a)), float(scene.ground(b))
        out.append(np.array([[a, y, ga], [b, y, gb], [b, y, gb + height], [a, y, ga + height]]))
    return out


def _render(scene: Scene, cfg: SynthConfig, rng: np.random.Generator,
            glare_rng: np.random.Generator | None = None) -> tuple[np.ndarray, list[float], np.ndarray]:
    """Render the frame; returns the BGR image, the visible fraction of every object and the depth map."""
    w, h = cfg.image_size
    p2, nominal = cfg.calibration()
    t = jittered_camera(nominal, scene.pitch, scene.roll)
    # sky gradient
    sky_top, sky_bottom = np.array([200, 140, 90], np.float32), np.array([235, 215, 200], np.float32)
    a = np.linspace(0, 1, h, dtype=np.float32)[:, None, None]
    column = np.round(sky_top * (1 - a) + sky_bottom * a).astype(np.uint8)  # (h, 1, 3)
    img = cv2.resize(column, (w, h), interpolation=cv2.INTER_NEAREST)
    cv = _Canvas(img, p2, t, (w, h), cfg.depth_downsample)
    far, back = 400.0, -20.0
    rh, wk = scene.road_half, scene.walk
    for q in _ground_quads(scene, back, far, -far, far):
        cv.poly(q, (95, 115, 100), ids=False)
    for q in _ground_quads(scene, back, far, -rh, rh):
        cv.poly(q, (80, 80, 82), ids=False, depth=False)
    for s in (-1, 1):
        for q in _ground_quads(scene, back, far, s * rh, s * (rh + wk)):
            cv.poly(q, (150, 150, 155), ids=False, depth=False)
    for x0 in np.arange(-scene.lane_phase - 6.0, 120.0, 6.0):  # dashed centre line, fixed on the road
        for q in _ground_quads(scene, x0, x0 + 3, -0.08, 0.08):
            cv.poly(q, (235, 235, 235), ids=False, depth=False)
    # buildings, far ones first
    window = (70, 60, 50) if scene.lighting != "dark" else (120, 200, 230)
    for s, x0, x1, bh, col in sorted(scene.buildings, key=lambda b: -b[1]):
        yb = s * (rh + wk)
        for q in _facade_quads(scene, x0, x1, yb, bh):
            cv.poly(q, col, ids=False)
        for xw in np.arange(x0 + 1.0, x1 - 1.0, 2.5):
            gw = float(scene.ground(xw + 0.6))
            for zw in np.arange(1.5, bh - 1.0, 3.0):
                cv.poly(np.array([[xw, yb, gw + zw], [xw + 1.2, yb, gw + zw], [xw + 1.2, yb, gw + zw + 1.4],
                                  [xw, yb, gw + zw + 1.4]]), window, ids=False, depth=False)
    # poles / trees, structures and objects in painter's order (far to near from the camera)
    items = ([("pole", p) for p in scene.poles] + [("part", p) for p in scene.parts]
             + [("obj", i) for i in range(len(scene.objects))])
    cx, cy = cv.cam_pos[:2]

    def dist(item):
        kind, v = item
        if kind == "part":  # the nearest point of its footprint (a bridge deck is long across the road)
            box = v[0]
            dx = max(box[0] - box[3] / 2 - cx, 0.0, cx - box[0] - box[3] / 2)
            dy = max(box[1] - box[4] / 2 - cy, 0.0, cy - box[1] - box[4] / 2)
            return -np.hypot(dx, dy)
        xy = v[:2] if kind == "pole" else scene.objects[v].box[:2]
        return -np.hypot(xy[0] - cx, xy[1] - cy)

    for kind, v in sorted(items, key=dist):
        if kind == "pole":
            x, y, r = v
            gz = float(scene.ground(x))
            hgt = 6.0 if r < 0.2 else 3.0
            trunk = (110, 110, 115) if r < 0.2 else (40, 60, 90)
            cv.cuboid(np.array([x, y, gz + hgt / 2, 2 * r, 2 * r, hgt, 0.0]), trunk)
            if r >= 0.2:
                cv.cuboid(np.array([x, y, gz + 4.2, 2.6, 2.6, 2.8, 0.3]), (40, 120, 50))
        elif kind == "part":
            cv.cuboid(v[0], v[1])
        elif np.hypot(*(scene.objects[v].box[:2] - cv.cam_pos[:2])) < 150.0:
            _draw_object(cv, scene.objects[v], v + 1, lighting=scene.lighting)
    # visible fraction of each annotated object from the id buffer vs its own full silhouette
    n_ids = len(scene.objects) + 1
    shown = np.rint(cv2.calcHist([cv.ids], [0], None, [n_ids], [0, n_ids]).reshape(-1)).astype(np.int64)
    visible = []
    m = np.zeros((h, w), np.uint8)
    solo = _Canvas(None, p2, t, (w, h))
    for i, o in enumerate(scene.objects):
        full = 0
        if o.label and shown[i + 1]:
            m[:] = 0
            _draw_object(solo, o, 0, mask=m)
            full = cv2.countNonZero(m)
        visible.append(float(shown[i + 1]) / full if full else 0.0)
    # exposure, then low-frequency and per-pixel sensor noise (8-bit arithmetic with saturation, as OpenCV's)
    lo = rng.standard_normal((max(h // 16, 2), max(w // 16, 2)), dtype=np.float32)
    scale = max(w / 484.0, 1.0)  # blur radii follow the resolution
    if scene.lighting == "dark":
        gain = float(rng.uniform(0.18, 0.3))
        img = cv2.add(cv2.addWeighted(img, gain, img, 0.0, 0.0), (12.0, 4.0, 0.0, 0.0))
        cv.image = img
        for pts, col in cv.lights:  # lights keep their brightness at night
            cv.poly(pts, col, ids=False, depth=False)
        sigma = 7.0
    elif scene.lighting == "shiny":
        gain = float(rng.uniform(1.3, 1.7))
        small = cv2.resize(img, (max(w // 4, 1), max(h // 4, 1)), interpolation=cv2.INTER_AREA)
        bright = cv2.addWeighted(small, gain, small, 0.0, 25.0 - 200.0)  # what over-exposes, saturated at 255
        bloom = cv2.resize(cv2.GaussianBlur(bright, (0, 0), 2.0 * scale), (w, h))  # sigma 8 px at 484 wide
        img = cv2.addWeighted(cv2.addWeighted(img, gain, img, 0.0, 25.0), 1.0, bloom, 0.6, 0.0)
        if cfg.glare > 0:  # its own random stream: the radar and the rest of the image are the glare-free world's
            img = _glare(img, cfg.glare, glare_rng if glare_rng is not None else np.random.default_rng(0))
        sigma = 3.0
    else:
        gain = float(rng.uniform(0.85, 1.12))
        img = cv2.addWeighted(img, gain, img, 0.0, 0.0)
        sigma = 3.0
    # a random 128 x 128 tile of per-pixel noise, tiled from a random offset (cheap at full resolution)
    tile = rng.standard_normal((128, 128, 3), dtype=np.float32) * np.float32(sigma)
    oy, ox = (int(v) for v in rng.integers(0, 128, 2))
    strip = np.tile(np.roll(tile, (-oy, -ox), axis=(0, 1)), (1, -(-w // 128), 1))[:, :w]
    noise = cv2.resize(np.repeat(lo[..., None] * np.float32(8.0 * gain), 3, axis=2), (w, h))
    for r0 in range(0, h, 128):
        noise[r0:r0 + 128] += strip[:min(128, h - r0)]
    img = cv2.add(img, noise, dtype=cv2.CV_8U)
    return cv2.GaussianBlur(img, (0, 0), 0.6 * scale), visible, cv.depth


def _glare(img: np.ndarray, strength: float, rng: np.random.Generator) -> np.ndarray:
    """Low sun in the lens (the ``glare`` knob, shiny frames): a veil that washes out the contrast (the image blended
    towards white by ``strength`` x U(0.35, 0.55)) and a bright glare disc around a sun position in the upper third
    (a Gaussian of sigma U(0.2, 0.35) x the width, peak ``strength`` x 255), both saturating at 255. ``rng`` is the
    clip's glare stream: the sun stays where it is through a clip."""
    h, w = img.shape[:2]
    veil = strength * float(rng.uniform(0.35, 0.55))
    cu, cv_ = float(rng.uniform(0.1, 0.9)) * w, float(rng.uniform(0.0, 0.33)) * h
    sig = float(rng.uniform(0.2, 0.35)) * w
    # the disc on a 1/8 grid, upsampled (smooth, cheap at full resolution)
    gw, gh = max(w // 8, 2), max(h // 8, 2)
    yy, xx = np.mgrid[0:gh, 0:gw].astype(np.float32)
    d2 = ((xx + 0.5) * (w / gw) - cu) ** 2 + ((yy + 0.5) * (h / gh) - cv_) ** 2
    disc = cv2.resize(np.exp(-d2 / np.float32(2 * sig * sig)) * np.float32(255.0 * strength), (w, h))
    out = img.astype(np.float32) * np.float32(1.0 - veil) + np.float32(255.0 * veil) + disc[..., None]
    return np.clip(out, 0, 255).astype(np.uint8)


def encode_depth(depth: np.ndarray) -> bytes:
    """A depth map (metres, 0 = none) as a KITTI depth-completion PNG: uint16 metres x 256, 0 where there is no
    depth or it does not fit (>= 256 m)."""
    d = np.round(np.asarray(depth, dtype=np.float64) * DEPTH_SCALE)
    d = np.where((d > 0) & (d <= 65535), d, 0).astype(np.uint16)
    ok, enc = cv2.imencode(".png", d, [cv2.IMWRITE_PNG_COMPRESSION, 3])
    assert ok, "OpenCV failed to encode a depth map"
    return enc.tobytes()


# ----------------------------------------------------------------------------------------------- radar ---


def _spherical_noise(p: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Measurement noise: range ~5 cm, azimuth ~0.35 deg, elevation ~2.5 deg (4D radars resolve height badly)."""
    r = np.linalg.norm(p, axis=1)
    az = np.arctan2(p[:, 1], p[:, 0])
    el = np.arcsin(np.clip(p[:, 2] / np.maximum(r, 1e-6), -1, 1))
    r = r + rng.normal(0, 0.05 + 0.002 * r)
    az = az + rng.normal(0, np.radians(0.35), len(r))
    el = el + rng.normal(0, np.radians(2.5), len(r))
    return np.column_stack([r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el)])


def _object_points(o: SceneObject, centre_xy: np.ndarray, scene: Scene, rng, scale: float) -> np.ndarray:
    """Points on the radar-facing vertical faces of an object at one scan; (n, 3)."""
    box = o.box.copy()
    box[2] += float(scene.ground(centre_xy[0]) - scene.ground(box[0]))  # it stands on the ground there
    box[:2] = centre_xy
    r = float(np.hypot(*centre_xy))
    lam = scale * o.radar_scale * o.model.radar_amp / (1.0 + (r / o.model.radar_r0) ** 2)
    n = int(rng.poisson(lam))
    if n == 0:
        return np.zeros((0, 3))
    faces = [(q, nrm) for q, nrm in _cuboid_faces(box) if abs(nrm[2]) < 0.5 and np.dot(nrm, q.mean(0)) < 0]
    if not faces:
        return np.zeros((0, 3))
    widths = np.array([np.linalg.norm(q[1] - q[0]) * abs(np.dot(nrm, q.mean(0))) / np.linalg.norm(q.mean(0))
                       for q, nrm in faces])
    choice = rng.choice(len(faces), n, p=widths / widths.sum())
    out = np.empty((n, 3))
    bottom = box[2] - box[5] / 2
    for k, (q, _) in enumerate(faces):
        sel = choice == k
        m = int(sel.sum())
        if m:
            a = rng.random(m)[:, None]
            base = q[0] + a * (q[1] - q[0]) if abs(q[0, 2] - q[1, 2]) < 1e-6 else q[0] + a * (q[3] - q[0])
            z = bottom + box[5] * rng.uniform(0.08, 0.9, m)
            out[sel] = np.column_stack([base[:, 0], base[:, 1], z])
    return out


def _part_points(box: np.ndarray, amp: float, rng, scale: float) -> np.ndarray:
    """Points on the faces of a static structure part that face the radar (undersides included); (n, 3)."""
    r = float(np.hypot(max(abs(box[0]) - box[3] / 2, 0.5), max(abs(box[1]) - box[4] / 2, 0.0)))
    n = int(rng.poisson(scale * amp / (1.0 + (r / 15.0) ** 2)))
    faces = [(q, nrm) for q, nrm in _cuboid_faces(box) if np.dot(nrm, q.mean(0)) < 0]
    if n == 0 or not faces:
        return np.zeros((0, 3))
    weights = np.array([np.linalg.norm(q[1] - q[0]) * np.linalg.norm(q[3] - q[0])
                        * abs(np.dot(nrm, q.mean(0))) / np.linalg.norm(q.mean(0)) for q, nrm in faces])
    choice = rng.choice(len(faces), n, p=weights / weights.sum())
    ab = rng.random((n, 2))
    q = np.stack([f[0] for f in faces])[choice]  # (n, 4, 3)
    return q[:, 0] + ab[:, :1] * (q[:, 1] - q[:, 0]) + ab[:, 1:] * (q[:, 3] - q[:, 0])


def _shadowed(points: np.ndarray, scene: Scene, positions: np.ndarray, own: np.ndarray) -> np.ndarray:
    """(n,) bool: a point lies behind (in azimuth and range) another object at that scan."""
    az = np.arctan2(points[:, 1], points[:, 0])
    rng_ = np.hypot(points[:, 0], points[:, 1])
    out = np.zeros(len(points), bool)
    for j, o in enumerate(scene.objects):
        if o.style == "poster":  # flat on a wall
            continue
        box = o.box.copy()
        box[:2] = positions[j]
        c = box_corners(box[None])[0, :4, :2]
        caz = np.arctan2(c[:, 1], c[:, 0])
        cr = np.hypot(c[:, 0], c[:, 1])
        inside = (az >= caz.min()) & (az <= caz.max()) & (rng_ > cr.max() + 0.2) & (own != j)
        out |= inside
    return out


def _outside_boxes(points: np.ndarray, scene: Scene, margin: float) -> np.ndarray:
    """(n,) bool: outside every object's box grown by ``margin`` metres on each side."""
    if not scene.objects or not len(points):
        return np.ones(len(points), bool)
    boxes = np.stack([o.box for o in scene.objects]) + np.array([0, 0, 0, 2, 2, 2, 0]) * margin
    return ~points_in_boxes(points, boxes).any(1)


def _radar_scans(scene: Scene, cfg: SynthConfig, rng: np.random.Generator) -> np.ndarray:
    """All scans of the frame in the current frame's coordinates: (N, 7) [x y z rcs v_r v_r_comp time]."""
    ego = np.array([scene.ego_speed, 0.0, 0.0])
    density = 1.0 if cfg.format == "vod" else 3.0  # TJ4DRadSet frames are denser single scans
    n_scans = N_SCANS if cfg.format == "vod" else 1
    rcs_obj = np.array([[_rcs_mean(o.model, cfg) + o.rcs_offset, o.model.rcs[1]] for o in scene.objects]).reshape(-1, 2)
    # moving clutter: clusters (swaying vegetation, flags, fans...) with their own Doppler, outside every object
    n_cl = int(rng.poisson(cfg.moving_clutter_clusters))
    r, az = rng.uniform(4, 70, n_cl), np.radians(rng.uniform(-50, 50, n_cl))
    cl_xy = np.column_stack([r * np.cos(az), r * np.sin(az)])
    cl = np.column_stack([cl_xy, scene.ground(cl_xy[:, 0]) + rng.uniform(0.2, 2.5, n_cl)])
    cl_v = rng.choice([-1.0, 1.0], n_cl) * rng.uniform(0.3, cfg.moving_clutter_speed, n_cl)
    ok = _outside_boxes(cl, scene, 1.5)
    cl, cl_v = cl[ok], cl_v[ok]
    rows = []
    for k in range(n_scans):
        positions = np.array([o.box[:2] - o.velocity * SCAN_DT * k for o in scene.objects]).reshape(-1, 2)
        pts, own = [], []
        for j, o in enumerate(scene.objects):
            p = _object_points(o, positions[j], scene, rng, density)
            pts.append(p)
            own.append(np.full(len(p), j))
        p_obj = np.concatenate(pts) if pts else np.zeros((0, 3))
        own_a = np.concatenate(own) if own else np.zeros(0, int)
        drop = _shadowed(p_obj, scene, positions, own_a) & (rng.random(len(p_obj)) < 0.85)
        p_obj, own_a = p_obj[~drop], own_a[~drop]
        p_obj = _spherical_noise(p_obj, rng)
        u = p_obj / np.maximum(np.linalg.norm(p_obj, axis=1, keepdims=True), 1e-6)
        vel3 = np.array([np.r_[o.velocity, 0.0] for o in scene.objects]).reshape(-1, 3)
        v_comp = np.einsum("ij,ij->i", vel3[own_a], u) if len(own_a) else np.zeros(0)
        md = np.array([o.model.micro_doppler for o in scene.objects])[own_a] if len(own_a) else np.zeros(0)
        v_comp = v_comp + rng.normal(0, 0.08 + md)
        rcs = rng.normal(rcs_obj[own_a, 0], rcs_obj[own_a, 1]) if len(own_a) else np.zeros(0)
        # multipath ghosts of object points: farther along (almost) the same ray, same Doppler, weak
        g = rng.random(len(p_obj)) < 0.07
        ghosts = p_obj[g] * rng.uniform(1.3, 2.0, (int(g.sum()), 1))
        ghosts = _spherical_noise(ghosts, rng)
        gv = v_comp[g]
        grcs = rng.normal(-18, 4, len(ghosts))
        # elevated structures and their supports: static, metal / concrete
        s_pts, s_rcs = [np.zeros((0, 3))], [np.zeros(0)]
        for box, _, amp, rcs_mean in scene.parts:
            p = _part_points(box, amp, rng, density)
            s_pts.append(p)
            s_rcs.append(rng.normal(rcs_mean, 5.0, len(p)))
        struct = _spherical_noise(np.concatenate(s_pts), rng)
        # clutter: facades, poles and trees, random ground returns
        n_wall = int(rng.poisson(50 * density))
        side = rng.choice([-1.0, 1.0], n_wall)
        wall_y = side * (scene.road_half + scene.walk + rng.normal(0, 0.15, n_wall))
        wall_x = rng.uniform(1, 90, n_wall)
        wall = np.column_stack([wall_x, wall_y, scene.ground(wall_x) + rng.uniform(0, 6, n_wall)])
        poles = scene.poles
        n_pole = int(rng.poisson(4 * len(poles) * density)) if len(poles) else 0
        pi = rng.integers(0, max(len(poles), 1), n_pole)
        pole_pts = (np.column_stack([poles[pi, 0], poles[pi, 1], scene.ground(poles[pi, 0])
                                     + rng.uniform(0.2, 4.0, n_pole)]) if n_pole else np.zeros((0, 3)))
        n_rand = int(rng.poisson(60 * density))
        r = rng.uniform(2, 95, n_rand)
        az = np.radians(rng.uniform(-60, 60, n_rand))
        rx = r * np.cos(az)
        rand = np.column_stack([rx, r * np.sin(az), scene.ground(rx) + rng.uniform(-0.3, 3.5, n_rand)])
        clutter = _spherical_noise(np.concatenate([wall, pole_pts, rand]), rng)
        c_rcs = np.concatenate(
            [rng.normal(-10, 7, len(wall)), rng.normal(2, 5, len(pole_pts)), rng.normal(-16, 8, n_rand)]
        )
        c_v = rng.normal(0, 0.06, len(clutter) + len(struct))
        # moving clutter of this scan
        n_mc = rng.poisson(cfg.moving_clutter_points, len(cl))
        who = np.repeat(np.arange(len(cl)), n_mc)
        mc = cl[who] + rng.normal(0, 0.3, (len(who), 3))
        mv = cl_v[who] + rng.normal(0, 0.1, len(who))
        mrcs = rng.normal(-8, 6, len(who))
        out_mc = _outside_boxes(mc, scene, 0.5)
        mc, mv, mrcs = mc[out_mc], mv[out_mc], mrcs[out_mc]
        allp = np.concatenate([p_obj, ghosts, struct, clutter, mc])
        v_comp_all = np.concatenate([v_comp, gv, c_v, mv])
        u_all = allp / np.maximum(np.linalg.norm(allp, axis=1, keepdims=True), 1e-6)
        v_r = v_comp_all - u_all @ ego  # relative radial velocity: object motion minus ego motion
        rcs_all = np.concatenate([rcs, grcs, np.concatenate(s_rcs), c_rcs, mrcs])
        az_all = np.degrees(np.arctan2(allp[:, 1], allp[:, 0]))
        keep = (np.abs(az_all) < 64) & (np.linalg.norm(allp, axis=1) < 100) & (allp[:, 0] > 0.2)
        t = np.full(len(allp), -float(k))
        rows.append(np.column_stack([allp, rcs_all, v_r, v_comp_all, t])[keep])
    out = np.concatenate(rows).astype(np.float32)
    return out[rng.permutation(len(out))]


def _tj4d_points(p7: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """VoD-schema points -> TJ4DRadSet schema [X Y Z V_r Range Power Alpha Beta] (angles in degrees).

    TJ4DRadSet's ``Beta`` sign convention is not documented; the generator writes the elevation angle.
    """
    xyz = p7[:, :3].astype(np.float32)
    rng_ = np.linalg.norm(xyz.astype(np.float64), axis=1)
    power = 12 + 0.45 * p7[:, 3] - 10 * np.log10(np.maximum(rng_, 1) / 10) + rng.normal(0, 1.5, len(p7))
    power = np.clip(power, 0.5, 30)
    alpha = -np.degrees(np.arctan2(xyz[:, 1], xyz[:, 0]))
    beta = np.degrees(np.arcsin(np.clip(xyz[:, 2] / np.maximum(rng_, 1e-6), -1, 1)))
    return np.column_stack([xyz, p7[:, 4], rng_, power, alpha, beta]).astype(np.float32)


# ---------------------------------------------------------------------------------------------- labels ---


def _occlusion_level(visible: float, fmt: str) -> int:
    if fmt == "vod":  # VoD: 0 fully visible, 1 partly, 2 largely occluded
        return 0 if visible > 0.8 else (1 if visible > 0.4 else 2)
    return 0 if visible > 0.8 else (1 if visible > 0.5 else (2 if visible > 0.2 else 3))


def _labels(scene: Scene, visible: list[float], cfg: SynthConfig) -> list[str]:
    """The annotated objects: within the range, in front of the camera, at least partly inside its view (2-D
    boxes from the recorded calibration, as the datasets derive theirs from the 3-D boxes)."""
    p2, t = cfg.calibration()
    w, h = cfg.image_size
    lines = []
    for o, vis in zip(scene.objects, visible):
        if not o.label:
            continue
        for name, box, tid in [(o.name, o.box, o.track_id)] + o.extra_labels:
            corners = box_corners(box[None])[0]
            in_front = np.all(corners @ t[2, :3] + t[2, 3] > 0.5)
            raw2d = boxes_to_image_2d(box[None], p2, t, None)[0]
            in_view = raw2d[2] > 0 and raw2d[0] < w and raw2d[3] > 0 and raw2d[1] < h
            if not (in_front and in_view) or np.hypot(box[0], box[1]) > cfg.max_range:
                continue
            loc, hwl, ry = radar_to_camera_boxes(box[None], t)
            occ = _occlusion_level(vis, cfg.format)
            if cfg.format == "vod":  # the truncated column holds the track id (VoD's tracking release)
                b2d = boxes_to_image_2d(box[None], p2, t, (w, h))[0]
                alpha = float(observation_angle(loc, ry)[0])
                lines.append(format_label_line(name, tid, occ, alpha, b2d, hwl[0], loc[0], float(ry[0])) + " 1")
            else:
                trunc = int(raw2d[0] < 0 or raw2d[1] < 0 or raw2d[2] > w or raw2d[3] > h)
                lines.append(format_label_line(name, trunc, occ, 0.0, raw2d, hwl[0], loc[0], float(ry[0])))
    return lines


# ----------------------------------------------------------------------------------------------- write ---


def _calib_text(cfg: SynthConfig) -> str:
    p2, t = cfg.calibration()

    def row(v):
        return " ".join(f"{x:.12e}" for x in np.asarray(v).reshape(-1))

    zeros = row(np.zeros(12))
    if cfg.format == "vod":
        lines = [f"P{i}: {row(p2)}" for i in range(4)]
        lines += [f"R0_rect: {row(np.eye(3))}", f"Tr_velo_to_cam: {row(t[:3])}", "Tr_imu_to_velo: "]
    else:
        lines = [f"P0: {zeros}", f"P1: {zeros}", f"P2: {row(p2)}", f"P3: {zeros}",
                 f"R0_rect: {row(np.eye(3))}", f"Tr_velo_to_cam: {row(t[:3])}", f"Tr_imu_to_cam: {row(t[:3])}"]
    return "\n".join(lines) + "\n"


class _Layout:
    """Where the generator writes each file (the real layouts, plus the depth maps)."""

    def __init__(self, root: Path, fmt: str) -> None:
        self.root, self.fmt = root, fmt
        if fmt == "vod":
            tr = root / "lidar" / "training"
            self.split_dir = root / "lidar" / "ImageSets"
            self.calib, self.image, self.label, self.tags, self.pose = (
                tr / "calib", tr / "image_2", tr / "label_2", tr / "tags", tr / "pose")
            self.radar = {v: root / v / "training" for v in ("radar", "radar_3frames", "radar_5frames")}
        else:
            tr = root / "training"
            self.split_dir = root / "ImageSets"
            self.calib, self.image, self.label, self.tags, self.pose = (
                tr / "calib", tr / "image_2", tr / "label_2", tr / "tags", None)
            self.radar = {"velodyne": tr}
        self.depth = tr / DEPTH_FOLDER

    def dirs(self) -> list[Path]:
        d = [self.split_dir, self.calib, self.image, self.label, self.tags, self.depth]
        if self.pose:
            d.append(self.pose)
        for base in self.radar.values():
            d.append(base / "velodyne")
            if self.fmt == "vod":
                d.append(base / "calib")
        return d

    def frame_files(self, fid: str) -> list[Path]:
        ext = ".jpg" if self.fmt == "vod" else ".png"
        files = [self.calib / f"{fid}.txt", self.image / f"{fid}{ext}", self.label / f"{fid}.txt",
                 self.tags / f"{fid}.json", self.depth / f"{fid}.png"]
        if self.pose:
            files.append(self.pose / f"{fid}.json")
        for base in self.radar.values():
            files.append(base / "velodyne" / f"{fid}.bin")
        return files


def frame_scene(cfg: SynthConfig, index: int) -> Scene:
    """The world of frame ``index`` in its radar frame (what the frame's files show)."""
    s, k = cfg.sequence_of(index)
    return _frame_scene(_clip(cfg, s), k, cfg)


def generate_frame(cfg: SynthConfig, index: int) -> dict[str, bytes | np.ndarray | str]:
    """Everything of frame ``index`` in memory: image and depth bytes, points, label, calib, tags and pose text."""
    s, k = cfg.sequence_of(index)
    clip = _clip(cfg, s)
    scene = _frame_scene(clip, k, cfg)
    rng = np.random.default_rng([cfg.seed, _FRAME_STREAM, s, k])
    image, visible, depth = _render(scene, cfg, rng, np.random.default_rng([cfg.seed, _GLARE_STREAM, s]))
    points = _radar_scans(scene, cfg, rng)
    if cfg.format == "vod":
        ok, enc = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, cfg.jpeg_quality])
    else:
        ok, enc = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, 3])
    assert ok, "OpenCV failed to encode a synthetic image"
    labels = _labels(scene, visible, cfg)
    tags = {"lighting": scene.lighting, "ego_speed": f"{scene.ego_speed:.2f}", "sequence": f"{s:04d}"}
    return {
        "image": enc.tobytes(),
        "depth": encode_depth(depth),
        "points": points if cfg.format == "vod" else _tj4d_points(points, rng),
        "label": "\n".join(labels) + ("\n" if labels else ""),
        "calib": _calib_text(cfg),
        "tags": json.dumps(tags, sort_keys=True),
        "pose": _pose_json(cfg, clip.ego_x(k)),
        "ego_speed": scene.ego_speed,
    }


def _pose_json(cfg: SynthConfig, ego_x: float) -> str:
    """VoD's pose file: camera <- odometry (the clip's first ego position), also written as map and UTM."""
    _, cam_T_radar = cfg.calibration()
    radar_T_odom = np.eye(4)
    radar_T_odom[0, 3] = -ego_x
    cam_T_odom = cam_T_radar @ radar_T_odom
    flat = [float(v) for v in cam_T_odom.reshape(-1)]
    return "\n".join(json.dumps({k: flat}) for k in ("odomToCamera", "mapToCamera", "UTMToCamera")) + "\n"


def _write_frame(root: Path, cfg: SynthConfig, i: int) -> None:
    """Generate frame ``i`` and write its files (each atomically: temp file + rename)."""
    layout = _Layout(root, cfg.format)
    fid = str(i).zfill(cfg.id_digits)
    fr = generate_frame(cfg, i)
    calib = fr["calib"].encode()
    write_bytes_atomic(layout.calib / f"{fid}.txt", calib)
    write_bytes_atomic(layout.label / f"{fid}.txt", fr["label"].encode())
    write_bytes_atomic(layout.tags / f"{fid}.json", (fr["tags"] + "\n").encode())
    write_bytes_atomic(layout.depth / f"{fid}.png", fr["depth"])
    if layout.pose:
        write_bytes_atomic(layout.pose / f"{fid}.json", fr["pose"].encode())
    pts = fr["points"]
    if cfg.format == "vod":
        t = pts[:, 6]
        for variant, n_scans in (("radar", 1), ("radar_3frames", 3), ("radar_5frames", 5)):
            base = layout.radar[variant]
            write_bytes_atomic(base / "calib" / f"{fid}.txt", calib)
            write_bytes_atomic(base / "velodyne" / f"{fid}.bin", pts[t > -n_scans].tobytes())
    else:
        write_bytes_atomic(layout.radar["velodyne"] / "velodyne" / f"{fid}.bin", pts.tobytes())
    ext = ".jpg" if cfg.format == "vod" else ".png"
    write_bytes_atomic(layout.image / f"{fid}{ext}", fr["image"])  # last: its presence marks the frame complete


MANIFEST = "synth_manifest.json"


def manifest_params(cfg: SynthConfig) -> dict:
    """What ``synth_manifest.json`` records of ``cfg`` (JSON types; ``max_range`` only where it is not the format's,
    ``glare`` only where it is on: the manifests of datasets made before these knobs stay valid)."""
    d = asdict(cfg)
    if d["max_range"] == DEFAULT_RANGE.get(cfg.format):  # the dataset's own range: as manifests before the knob
        del d["max_range"]
    if d["glare"] == 0.0:
        del d["glare"]
    return json.loads(json.dumps(d, sort_keys=True))


def check_output_folder(root: str | Path, cfg: SynthConfig) -> bool:
    """Whether ``root`` may receive the dataset of ``cfg``; True when it already holds (part of) that dataset.

    The generator writes only into a missing or empty folder, or one holding its own ``synth_manifest.json``
    for the same parameters (then it resumes). Nothing is written here.

    Raises:
        ForeignFolderError: ``root`` is a file, a non-empty folder without the manifest (a user's data, e.g. a
            real dataset) or a synthetic dataset generated with other parameters.
    """
    root = Path(root)
    expected = f"a missing or empty folder, or a synthetic dataset generated with the same parameters (its {MANIFEST})"
    untouched = "; nothing was written"

    def refuse(path: Path, field: str, exp: str, got: str) -> ForeignFolderError:
        return ForeignFolderError(path, field, exp, got + untouched)

    try:
        st = root.stat()
    except FileNotFoundError:
        if root.is_symlink():
            raise refuse(root, "output folder", expected, f"a dangling symbolic link to {os.readlink(root)}") from None
        return False
    except OSError as e:
        raise refuse(root, "output folder", expected, e.strerror or type(e).__name__) from None
    if not stat.S_ISDIR(st.st_mode):
        raise refuse(root, "output folder", expected, "a file")
    try:
        entries = sorted(os.listdir(root))
    except OSError as e:
        raise refuse(root, "output folder", expected, e.strerror or type(e).__name__) from None
    manifest = root / MANIFEST
    if MANIFEST in entries:
        try:
            have = json.loads(manifest.read_text())
        except OSError as e:
            raise refuse(manifest, "manifest", "a readable synthetic-dataset manifest",
                         e.strerror or type(e).__name__) from None
        except ValueError:
            have = None
        if not isinstance(have, dict):
            raise refuse(manifest, "manifest", "the JSON object written by lxl-data synth", "something else")
        want = manifest_params(cfg)
        if have != want:
            diff = ", ".join(f"{k}={have.get(k)!r} (not {want.get(k)!r})"
                             for k in sorted(set(have) | set(want)) if have.get(k) != want.get(k))
            raise refuse(manifest, "manifest", "a synthetic dataset generated with the same parameters "
                         "(use another output folder)", f"one generated with {diff}")
        return True
    # what an interrupted first write of the manifest leaves (lxl.io's temporary file) is not a user's data
    others = [e for e in entries if not (e.startswith(f".{MANIFEST}.") and e.endswith(".tmp"))]
    if others:
        shown = ", ".join(repr(e) for e in others[:3]) + (", ..." if len(others) > 3 else "")
        raise refuse(root, "output folder", expected,
                     f"a non-empty folder without {MANIFEST} ({len(others)} entries: {shown})")
    return False


def generate_dataset(root: str | Path, cfg: SynthConfig, progress: bool = True, workers: int | None = None) -> Path:
    """Write ``cfg.frames`` frames under ``root`` in the real layout; returns the dataset folder.

    ``workers`` processes generate frames in parallel (default: the CPUs, for 32 frames or more).

    ``root`` becomes the ``view_of_delft_PUBLIC`` (VoD) or ``TJ4DRadSet_4DRadar`` (TJ4D) folder. It must be
    missing, empty, or hold a dataset generated with the same config (``synth_manifest.json``): then the run
    resumes, skipping frames whose files all exist (their bytes would be identical). Anything else (a user's
    folder, e.g. a real dataset, or another config's dataset) is refused before anything is written. The
    manifest is written first, so that an interrupted generation can be resumed.

    Raises:
        ForeignFolderError: see :func:`check_output_folder`.
    """
    root = Path(root)
    layout = _Layout(root, cfg.format)
    manifest = root / MANIFEST
    if not check_output_folder(root, cfg):
        root.mkdir(parents=True, exist_ok=True)
        write_bytes_atomic(manifest, (json.dumps(manifest_params(cfg), sort_keys=True) + "\n").encode())
    for d in layout.dirs():
        d.mkdir(parents=True, exist_ok=True)
    if cfg.format == "vod":  # the release symlinks labels, images and poses into every radar folder
        for base in layout.radar.values():
            for name, target in (("image_2", layout.image), ("label_2", layout.label), ("pose", layout.pose)):
                link = base / name
                if not link.exists() and not link.is_symlink():
                    link.symlink_to(os.path.relpath(target, base))
    ids = [str(i).zfill(cfg.id_digits) for i in range(cfg.frames)]
    todo = [i for i, fid in enumerate(ids) if not all(p.exists() for p in layout.frame_files(fid))]
    if workers is None:  # a process pool pays off only for a few dozen frames or more
        workers = min(os.cpu_count() or 1, len(todo) // 16)
    workers = max(1, min(int(workers), len(todo)))
    bar = tqdm(total=len(ids), initial=len(ids) - len(todo), desc=f"synth {cfg.format}", unit="frame",
               disable=not progress)
    if workers == 1:
        for i in todo:
            _write_frame(root, cfg, i)
            bar.update()
    else:  # a frame depends on its clip's and its own seed only, so the bytes do not depend on the worker count
        with multiprocessing.get_context("spawn").Pool(workers) as pool:
            for _ in pool.imap_unordered(functools.partial(_write_frame, root, cfg), todo):
                bar.update()
    bar.close()
    train, val = split_ids(cfg)
    write_bytes_atomic(layout.split_dir / "train.txt", ("\n".join(train) + "\n").encode())
    write_bytes_atomic(layout.split_dir / "val.txt", ("\n".join(val) + "\n").encode())
    write_bytes_atomic(layout.split_dir / "test.txt", b"")
    return root
