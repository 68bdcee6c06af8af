"""Readers for the real on-disk layouts of View-of-Delft and TJ4DRadSet.

Both datasets use KITTI-style folders; they differ in paths, id width, image format, radar point schema and
class list, which a :class:`DatasetSpec` records. A reader is a ``Sequence[Sample]`` over one split, in
split-file order, returning raw (untransformed) samples. Every malformed input raises
:class:`~lxl.errors.DataFormatError` naming the file (and line) and what was expected.
"""

from __future__ import annotations

import json
import struct
from abc import abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from lxl.data.kitti import KittiCalib, KittiLabels, parse_calib_file, parse_label_file
from lxl.errors import DataFormatError
from lxl.geometry import camera_to_radar_boxes
from lxl.types import Sample

VOD_CLASSES = (
    "Car", "Pedestrian", "Cyclist", "rider", "bicycle", "bicycle_rack", "human_depiction", "moped_scooter",
    "motor", "truck", "ride_other", "vehicle_other", "ride_uncertain",
)
TJ4D_CLASSES = ("Car", "Pedestrian", "Cyclist", "Truck", "Other")

VOD_POINT_FEATURES = ("x", "y", "z", "rcs", "v_r", "v_r_comp", "time")
TJ4D_POINT_FEATURES = ("x", "y", "z", "v_r", "range", "power", "alpha", "beta")

VOD_RADAR_VARIANTS = ("radar", "radar_3frames", "radar_5frames")


@dataclass(frozen=True)
class DatasetSpec:
    """What differs between the two datasets' layouts."""

    name: str
    point_features: tuple[str, ...]
    classes: tuple[str, ...]
    id_digits: int
    image_ext: str
    default_image_size: tuple[int, int]  # (W, H), used only when no image file exists (radar-only mode)
    radar_variants: tuple[str, ...]
    default_radar: str


VOD = DatasetSpec(
    name="vod", point_features=VOD_POINT_FEATURES, classes=VOD_CLASSES, id_digits=5, image_ext=".jpg",
    default_image_size=(1936, 1216), radar_variants=VOD_RADAR_VARIANTS, default_radar="radar_5frames",
)
# TJ4DRadSet's image size is not stated in its sources (its images are distributed separately); 1280x960 is
# assumed for the radar-only field-of-view filter when no image is present, and is overridable.
TJ4D = DatasetSpec(
    name="tj4d", point_features=TJ4D_POINT_FEATURES, classes=TJ4D_CLASSES, id_digits=6, image_ext=".png",
    default_image_size=(1280, 960), radar_variants=("velodyne",), default_radar="velodyne",
)
SPECS = {"vod": VOD, "tj4d": TJ4D}


def read_image_size(path: Path) -> tuple[int, int] | None:
    """(W, H) from a JPEG or PNG header without decoding the image; None if it cannot be read."""
    try:
        with open(path, "rb") as f:
            head = f.read(26)
            if head[:8] == b"\x89PNG\r\n\x1a\n":
                w, h = struct.unpack(">II", head[16:24])
                return int(w), int(h)
            if head[:2] != b"\xff\xd8":
                return None
            f.seek(2)
            while True:
                marker = f.read(2)
                if len(marker) < 2 or marker[0] != 0xFF:
                    return None
                if marker[1] in (0xD8, 0x01) or 0xD0 <= marker[1] <= 0xD7:
                    continue
                (length,) = struct.unpack(">H", f.read(2))
                if marker[1] in (0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF):
                    h, w = struct.unpack(">xHH", f.read(5))
                    return int(w), int(h)
                f.seek(length - 2, 1)
    except (OSError, struct.error):
        return None


def read_points(path: Path, spec: DatasetSpec) -> np.ndarray:
    """Read a radar ``.bin`` (float32, N x F) and validate it.

    Raises:
        DataFormatError: missing file; a size that is not a multiple of ``4 * F`` bytes (truncated or
            wrong-width); non-finite values; for VoD a ``time`` column that is not an integer scan index <= 0;
            for TJ4DRadSet a ``Range`` column that does not equal ``|xyz|`` (both signs of a wrong width).
    """
    nf = len(spec.point_features)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise DataFormatError(path, "file", "an existing radar point file", "missing") from None
    if len(raw) % (4 * nf):
        raise DataFormatError(
            path, "size", f"a multiple of {4 * nf} bytes (float32 N x {nf}: {list(spec.point_features)})",
            f"{len(raw)} bytes (truncated or wrong width)",
        )
    pts = np.frombuffer(raw, dtype=np.float32).reshape(-1, nf).copy()
    bad = ~np.isfinite(pts)
    if bad.any():
        row, col = np.argwhere(bad)[0]
        raise DataFormatError(
            path, f"point {row} field '{spec.point_features[col]}'", "a finite float32", str(pts[row, col])
        )
    if len(pts) and spec.name == "vod":
        t = pts[:, 6]
        if np.any(t > 0) or np.any(t != np.round(t)) or np.any(t < -100):
            i = int(np.flatnonzero((t > 0) | (t != np.round(t)) | (t < -100))[0])
            raise DataFormatError(
                path, f"point {i} field 'time' (column 7)",
                "an integer scan index <= 0 (is the file N x 7 float32?)", str(t[i]),
            )
    if len(pts) and spec.name == "tj4d":
        rng = np.linalg.norm(pts[:, :3].astype(np.float64), axis=1)
        err = np.abs(rng - pts[:, 4])
        bad_r = err > 0.01 + 1e-3 * rng
        if bad_r.any():
            i = int(np.flatnonzero(bad_r)[0])
            raise DataFormatError(
                path, f"point {i} field 'Range' (column 5)",
                f"|xyz| = {rng[i]:.3f} (is the file N x 8 float32?)", str(pts[i, 4]),
            )
    return pts


def read_tags(path: Path) -> dict[str, str]:
    """Optional per-frame tags: a JSON object of string -> string; ``{}`` when the file is absent."""
    if not path.exists():
        return {}
    try:
        obj = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise DataFormatError(path, "tags", "a JSON object of string values", f"invalid JSON ({e.msg})",
                              line=e.lineno) from None
    if not isinstance(obj, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in obj.items()):
        raise DataFormatError(path, "tags", "a JSON object of string values", type(obj).__name__)
    return obj


def read_split(path: Path, digits: int) -> list[str]:
    """Frame ids of a split file, zero-padded to ``digits``."""
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise DataFormatError(path, "split file", "an existing ImageSets/<split>.txt", "missing") from None
    ids = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s:
            continue
        if not s.isdigit() or len(s) > digits:
            raise DataFormatError(path, "frame id", f"an integer id of at most {digits} digits", repr(s),
                                  line=lineno)
        ids.append(s.zfill(digits))
    return ids


class KittiLayoutDataset(Sequence[Sample]):
    """Common machinery of the two readers; subclasses say where each file lives."""

    spec: DatasetSpec

    def __init__(
        self,
        root: str | Path,
        split: str = "train",
        radar: str | None = None,
        images: bool = True,
        image_size: tuple[int, int] | None = None,
    ) -> None:
        self.root = self._resolve_root(Path(root))
        self.split = split
        self.radar = radar or self.spec.default_radar
        if self.radar not in self.spec.radar_variants:
            raise ValueError(
                f"{self.spec.name}: radar variant {self.radar!r} unknown; expected one of "
                f"{list(self.spec.radar_variants)}"
            )
        self.images = images
        self.fallback_image_size = tuple(image_size) if image_size else self.spec.default_image_size
        self.frame_ids = read_split(self.split_file, self.spec.id_digits)

    # --- layout (overridden) -------------------------------------------------------------------------
    @classmethod
    def _resolve_root(cls, root: Path) -> Path:
        return root

    @property
    @abstractmethod
    def split_file(self) -> Path:
        """``ImageSets/<split>.txt``."""

    @abstractmethod
    def points_path(self, fid: str) -> Path:
        """Where frame ``fid``'s file lives."""

    @abstractmethod
    def calib_path(self, fid: str) -> Path:
        """Where frame ``fid``'s file lives."""

    @abstractmethod
    def label_path(self, fid: str) -> Path:
        """Where frame ``fid``'s file lives."""

    @abstractmethod
    def image_path(self, fid: str) -> Path:
        """Where frame ``fid``'s file lives."""

    @abstractmethod
    def tags_path(self, fid: str) -> Path:
        """Where frame ``fid``'s file lives."""

    # --- reading ------------------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.frame_ids)

    def __getitem__(self, index):  # type: ignore[override]
        if isinstance(index, slice):
            return [self[i] for i in range(*index.indices(len(self)))]
        return self.load(self.frame_ids[index])

    def read_calib(self, fid: str) -> KittiCalib:
        return parse_calib_file(self.calib_path(fid))

    def read_labels(self, fid: str) -> KittiLabels:
        path = self.label_path(fid)
        if self.split == "test" and not path.exists():
            return KittiLabels.empty()
        return parse_label_file(path, classes=self.spec.classes)

    def load(self, fid: str) -> Sample:
        """Read one frame by id."""
        calib = self.read_calib(fid)
        labels = self.read_labels(fid)
        points = read_points(self.points_path(fid), self.spec)
        img_path = self.image_path(fid)
        image = None
        if self.images:
            if not img_path.exists():
                raise DataFormatError(
                    img_path, "image", f"an existing {self.spec.image_ext} camera image "
                    "(open the dataset with images=False / --no-images for radar-only use)", "missing",
                )
            image = cv2.imread(str(img_path), cv2.IMREAD_COLOR)
            if image is None:
                raise DataFormatError(img_path, "image", f"a decodable {self.spec.image_ext} image",
                                      "unreadable data")
            size = (image.shape[1], image.shape[0])
        else:
            size = read_image_size(img_path) if img_path.exists() else None
            size = size or self.fallback_image_size
        boxes = camera_to_radar_boxes(labels.location, labels.dims_hwl, labels.rotation_y, calib.cam_T_radar)
        return Sample(
            frame_id=fid,
            dataset=self.spec.name,
            points=points,
            point_features=self.spec.point_features,
            image=image,
            image_size=size,
            cam_T_radar=calib.cam_T_radar,
            img_T_cam=calib.img_T_cam,
            boxes=boxes,
            names=labels.names,
            tags=read_tags(self.tags_path(fid)),
        )


class VoDDataset(KittiLayoutDataset):
    """View-of-Delft (``view_of_delft_PUBLIC/``): 5-digit ids, ``radar``/``radar_3frames``/``radar_5frames``.

    Labels and images are read from ``lidar/training`` (the radar folders hold symlinks to the same files);
    calibration from ``<radar variant>/training/calib`` (radar -> camera), falling back to
    ``radar/training/calib`` where a variant folder has none.
    """

    spec = VOD

    @classmethod
    def _resolve_root(cls, root: Path) -> Path:
        if not (root / "lidar").exists() and (root / "view_of_delft_PUBLIC" / "lidar").exists():
            return root / "view_of_delft_PUBLIC"
        return root

    @property
    def split_file(self) -> Path:
        return self.root / "lidar" / "ImageSets" / f"{self.split}.txt"

    def points_path(self, fid: str) -> Path:
        return self.root / self.radar / "training" / "velodyne" / f"{fid}.bin"

    def calib_path(self, fid: str) -> Path:
        p = self.root / self.radar / "training" / "calib" / f"{fid}.txt"
        if not p.exists():
            fallback = self.root / "radar" / "training" / "calib" / f"{fid}.txt"
            if fallback.exists():
                return fallback
        return p

    def label_path(self, fid: str) -> Path:
        return self.root / "lidar" / "training" / "label_2" / f"{fid}.txt"

    def image_path(self, fid: str) -> Path:
        return self.root / "lidar" / "training" / "image_2" / f"{fid}{self.spec.image_ext}"

    def tags_path(self, fid: str) -> Path:
        return self.root / "lidar" / "training" / "tags" / f"{fid}.json"


class TJ4DDataset(KittiLayoutDataset):
    """TJ4DRadSet (``TJ4DRadSet_4DRadar/``): 6-digit ids, radar in ``training/velodyne``, PNG images."""

    spec = TJ4D

    @classmethod
    def _resolve_root(cls, root: Path) -> Path:
        if not (root / "ImageSets").exists() and (root / "TJ4DRadSet_4DRadar" / "ImageSets").exists():
            return root / "TJ4DRadSet_4DRadar"
        return root

    @property
    def split_file(self) -> Path:
        return self.root / "ImageSets" / f"{self.split}.txt"

    def points_path(self, fid: str) -> Path:
        return self.root / "training" / "velodyne" / f"{fid}.bin"

    def calib_path(self, fid: str) -> Path:
        return self.root / "training" / "calib" / f"{fid}.txt"

    def label_path(self, fid: str) -> Path:
        return self.root / "training" / "label_2" / f"{fid}.txt"

    def image_path(self, fid: str) -> Path:
        return self.root / "training" / "image_2" / f"{fid}{self.spec.image_ext}"

    def tags_path(self, fid: str) -> Path:
        return self.root / "training" / "tags" / f"{fid}.json"


READERS: dict[str, type[KittiLayoutDataset]] = {"vod": VoDDataset, "tj4d": TJ4DDataset}


def open_dataset(
    root: str | Path,
    dataset: str = "vod",
    split: str = "train",
    radar: str | None = None,
    images: bool = True,
    image_size: tuple[int, int] | None = None,
) -> KittiLayoutDataset:
    """Open one split of a dataset in its real on-disk layout.

    Args:
        root: the dataset folder (``view_of_delft_PUBLIC`` / ``TJ4DRadSet_4DRadar``, or their parent).
        dataset: ``"vod"`` or ``"tj4d"``.
        split: the ``ImageSets`` split name (``train``, ``val``, ``test``, ...).
        radar: VoD ``radar`` | ``radar_3frames`` | ``radar_5frames`` (default); TJ4D has one variant.
        images: False is the explicit radar-only mode; otherwise a missing image is an error.
        image_size: (W, H) assumed in radar-only mode when no image file exists.

    Returns:
        A sequence of raw :class:`~lxl.types.Sample` in split-file order.
    """
    try:
        cls = READERS[dataset]
    except KeyError:
        raise ValueError(f"unknown dataset {dataset!r}; expected one of {sorted(READERS)}") from None
    return cls(root, split=split, radar=radar, images=images, image_size=image_size)
