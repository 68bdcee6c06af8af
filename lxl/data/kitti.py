"""KITTI-style text files shared by VoD and TJ4DRadSet: labels (camera frame) and calibration.

Used by the dataset readers, by the evaluator (ground truth and predictions) and by the prediction
writer, so that every one of them parses and fails the same way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lxl.errors import DataFormatError

LABEL_COLUMNS = (
    "type truncated occluded alpha x1 y1 x2 y2 h w l x y z rotation_y [score]"
)


@dataclass(frozen=True)
class KittiLabels:
    """The objects of one KITTI label (or prediction) file, as arrays of length K.

    Attributes:
        names: (K,) class names as written.
        truncated, alpha, rotation_y, score: (K,) float64 (``score`` is None without a 16th column).
        occluded: (K,) int64.
        bbox: (K, 4) ``x1 y1 x2 y2`` pixels.
        dims_hwl: (K, 3) ``h w l`` metres (KITTI order).
        location: (K, 3) bottom centre in the camera frame.
        lines: (K,) 1-based line numbers in the file (for error messages).
    """

    names: tuple[str, ...]
    truncated: np.ndarray
    occluded: np.ndarray
    alpha: np.ndarray
    bbox: np.ndarray
    dims_hwl: np.ndarray
    location: np.ndarray
    rotation_y: np.ndarray
    score: np.ndarray | None
    lines: np.ndarray

    def __len__(self) -> int:
        return len(self.names)

    @staticmethod
    def empty(with_score: bool = False) -> KittiLabels:
        z = np.zeros(0)
        return KittiLabels(
            (), z, np.zeros(0, np.int64), z, np.zeros((0, 4)), np.zeros((0, 3)), np.zeros((0, 3)), z,
            z.copy() if with_score else None, np.zeros(0, np.int64),
        )

    def select(self, mask: np.ndarray) -> KittiLabels:
        idx = np.flatnonzero(mask)
        return KittiLabels(
            tuple(self.names[i] for i in idx), self.truncated[idx], self.occluded[idx], self.alpha[idx],
            self.bbox[idx], self.dims_hwl[idx], self.location[idx], self.rotation_y[idx],
            None if self.score is None else self.score[idx], self.lines[idx],
        )


def _parse_float(path, lineno, field, text) -> float:
    try:
        v = float(text)
    except ValueError:
        raise DataFormatError(path, field, "a number", repr(text), line=lineno) from None
    if not math.isfinite(v):
        raise DataFormatError(path, field, "a finite number", repr(text), line=lineno)
    return v


_NUMERIC_FIELDS = ("truncated", "occluded", "alpha", "x1", "y1", "x2", "y2", "h", "w", "l", "x", "y", "z",
                   "rotation_y")


def parse_label_file(
    path: str | Path,
    classes: tuple[str, ...] | None = None,
    require_score: bool = False,
) -> KittiLabels:
    """Parse a KITTI label/prediction file with 15 or 16 whitespace-separated columns.

    Args:
        path: the ``.txt`` file. An empty file is a frame without objects.
        classes: if given, every ``type`` must be one of them (case-sensitive, as written on disk).
        require_score: predictions need the 16th ``score`` column on every line.

    Raises:
        DataFormatError: naming the file, the line and the field, for a missing file, a wrong column count,
            a non-numeric or non-finite field, a non-integer ``occluded``, a negative size, an unknown class,
            or files mixing 15 and 16 columns.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise DataFormatError(path, "file", "an existing KITTI label file", "missing") from None
    except UnicodeDecodeError:
        raise DataFormatError(path, "file", "a text file", "binary content") from None
    names, rows, scores, linenos = [], [], [], []
    ncols_seen = None
    for lineno, raw in enumerate(text.splitlines(), start=1):
        parts = raw.split()
        if not parts:
            continue
        if len(parts) not in (15, 16):
            raise DataFormatError(
                path, "columns", f"15 or 16 columns ({LABEL_COLUMNS})", f"{len(parts)}", line=lineno
            )
        if ncols_seen is None:
            ncols_seen = len(parts)
        elif len(parts) != ncols_seen:
            raise DataFormatError(
                path, "columns", f"the same column count on every line ({ncols_seen})", f"{len(parts)}",
                line=lineno,
            )
        name = parts[0]
        if classes is not None and name not in classes:
            raise DataFormatError(path, "type", f"one of {list(classes)}", repr(name), line=lineno)
        vals = [_parse_float(path, lineno, f, t) for f, t in zip(_NUMERIC_FIELDS, parts[1:15])]
        if vals[1] != int(vals[1]):
            raise DataFormatError(path, "occluded", "an integer", repr(parts[2]), line=lineno)
        for f, v in zip(("h", "w", "l"), vals[7:10]):
            if v < 0:
                raise DataFormatError(path, f, "a non-negative size", repr(v), line=lineno)
        if len(parts) == 16:
            scores.append(_parse_float(path, lineno, "score", parts[15]))
        names.append(name)
        rows.append(vals)
        linenos.append(lineno)
    if require_score and rows and ncols_seen != 16:
        raise DataFormatError(path, "score", "a 16th column (detection score) on every line", "15 columns",
                              line=int(linenos[0]))
    if not rows:
        return KittiLabels.empty(with_score=require_score)
    a = np.asarray(rows, dtype=np.float64)
    return KittiLabels(
        names=tuple(names),
        truncated=a[:, 0],
        occluded=a[:, 1].astype(np.int64),
        alpha=a[:, 2],
        bbox=a[:, 3:7],
        dims_hwl=a[:, 7:10],
        location=a[:, 10:13],
        rotation_y=a[:, 13],
        score=np.asarray(scores) if ncols_seen == 16 else None,
        lines=np.asarray(linenos, dtype=np.int64),
    )


def format_label_line(
    name: str,
    truncated: float,
    occluded: int,
    alpha: float,
    bbox: np.ndarray,
    dims_hwl: np.ndarray,
    location: np.ndarray,
    rotation_y: float,
    score: float | None = None,
) -> str:
    """One KITTI line (no newline). ``truncated``/``occluded`` are written as integers when integral."""

    def num(v: float) -> str:
        return repr(int(v)) if float(v).is_integer() and abs(v) < 1e6 else f"{float(v):.6f}"

    fields = [name, num(truncated), str(int(occluded)), f"{alpha:.6f}"]
    fields += [f"{v:.4f}" for v in bbox]
    fields += [f"{v:.6f}" for v in dims_hwl]
    fields += [f"{v:.6f}" for v in location]
    fields.append(f"{rotation_y:.6f}")
    if score is not None:
        fields.append(f"{score:.6f}")
    return " ".join(fields)


@dataclass(frozen=True)
class KittiCalib:
    """Calibration of one frame.

    Attributes:
        img_T_cam: (3, 4) float64, the ``P2`` projection.
        cam_T_radar: (4, 4) float64, ``R0_rect @ Tr_velo_to_cam`` (in VoD's radar folders and in TJ4DRadSet
            ``Tr_velo_to_cam`` is radar -> camera).
    """

    img_T_cam: np.ndarray
    cam_T_radar: np.ndarray


# Calibration keys by line index, as the VoD devkit reads them (P2 = line 2, Tr_velo_to_cam = line 5).
_CALIB_KEYS = ("P0", "P1", "P2", "P3", "R0_rect", "Tr_velo_to_cam")


def parse_calib_file(path: str | Path) -> KittiCalib:
    """Read a KITTI-style calib file by line index, checking each line's key and value count.

    Raises:
        DataFormatError: missing file, fewer than 6 lines, a line whose key is not the expected one, a wrong
            number of values, non-numeric or non-finite values, or a singular ``Tr_velo_to_cam``.
    """
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except FileNotFoundError:
        raise DataFormatError(path, "file", "an existing calibration file", "missing") from None
    if len(lines) < len(_CALIB_KEYS):
        raise DataFormatError(
            path, "lines", f"at least {len(_CALIB_KEYS)} lines ({', '.join(_CALIB_KEYS)})", f"{len(lines)}"
        )
    values = {}
    for idx, key in enumerate(_CALIB_KEYS):
        raw = lines[idx]
        head, sep, rest = raw.partition(":")
        if not sep or head.strip() != key:
            raise DataFormatError(path, f"line {idx + 1} key", f"'{key}:'", repr(head.strip()), line=idx + 1)
        n_expected = 9 if key == "R0_rect" else 12
        parts = rest.split()
        if key in ("P2", "R0_rect", "Tr_velo_to_cam"):
            if len(parts) != n_expected:
                raise DataFormatError(path, key, f"{n_expected} numbers", f"{len(parts)}", line=idx + 1)
            values[key] = np.array([_parse_float(path, idx + 1, key, t) for t in parts], dtype=np.float64)
    p2 = values["P2"].reshape(3, 4)
    if p2[0, 0] == 0 or p2[1, 1] == 0 or p2[2, 2] == 0:
        raise DataFormatError(path, "P2", "a camera projection with non-zero focal lengths", "zeros", line=3)
    r0 = np.eye(4)
    r0[:3, :3] = values["R0_rect"].reshape(3, 3)
    tr = np.eye(4)
    tr[:3, :] = values["Tr_velo_to_cam"].reshape(3, 4)
    if abs(np.linalg.det(tr[:3, :3])) < 1e-6:
        raise DataFormatError(path, "Tr_velo_to_cam", "an invertible 3x4 transform", "a singular one", line=6)
    return KittiCalib(img_T_cam=p2, cam_T_radar=r0 @ tr)


def format_calib(img_T_cam: np.ndarray, cam_T_radar: np.ndarray, imu_key: str = "Tr_imu_to_velo") -> str:
    """Write a calib file in the VoD/KITTI line order (P0..P3 = P2, R0_rect = identity)."""

    def row(v):
        return " ".join(f"{x:.12e}" for x in np.asarray(v).reshape(-1))

    p = row(img_T_cam)
    lines = [f"P{i}: {p}" for i in range(4)]
    lines.append(f"R0_rect: {row(np.eye(3))}")
    lines.append(f"Tr_velo_to_cam: {row(cam_T_radar[:3, :])}")
    lines.append(f"{imu_key}: ")
    return "\n".join(lines) + "\n"
