"""KITTI-style text files shared by VoD and TJ4DRadSet: labels (camera frame) and calibration.

Used by the dataset readers, by the evaluator (ground truth and predictions) and by the prediction
writer, so that every one of them parses and fails the same way. This module (like the whole evaluation
path) imports numpy only: no torch, no OpenCV.

``DontCare`` lines (KITTI's ignored regions, written
``DontCare -1 -1 -10 x1 y1 x2 y2 -1 -1 -1 -1000 -1000 -1000 -10`` with an optional score column) are accepted
and kept as written: only their image box means something (the official evaluation forgives 2-D false
positives inside it). Code that wants objects only uses :meth:`KittiLabels.without_dontcare`.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lxl.errors import DataFormatError

LABEL_COLUMNS = (
    "type truncated occluded alpha x1 y1 x2 y2 h w l x y z rotation_y [score]"
)
#: The KITTI name of an ignored image region (compared case-sensitively, as the official devkit does).
DONTCARE = "DontCare"


@dataclass(frozen=True)
class KittiLabels:
    """The objects of one KITTI label (or prediction) file, as arrays of length K.

    ``DontCare`` regions are kept as written (see the module docstring); :attr:`dontcare` marks them and
    :meth:`without_dontcare` drops them.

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

    @property
    def dontcare(self) -> np.ndarray:
        """(K,) bool: the line is a ``DontCare`` region (name exactly ``DontCare``), not an object."""
        return np.fromiter((n == DONTCARE for n in self.names), dtype=bool, count=len(self.names))

    def without_dontcare(self) -> KittiLabels:
        """The objects only: every line except the ``DontCare`` regions, in file order (``self`` if none)."""
        mask = self.dontcare
        return self if not mask.any() else self.select(~mask)

    def select(self, mask: np.ndarray) -> KittiLabels:
        """The lines where ``mask`` (K,) is true, in file order."""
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
_SIZE_COLUMNS = slice(7, 10)  # h, w, l inside the 14 numeric fields


def parse_label_file(
    path: str | Path,
    classes: tuple[str, ...] | None = None,
    require_score: bool = False,
) -> KittiLabels:
    """Parse a KITTI label/prediction file with 15 or 16 whitespace-separated columns.

    ``DontCare`` lines are accepted whatever ``classes`` says, with any (e.g. the standard ``-1``) sizes, and
    kept as written; drop them with :meth:`KittiLabels.without_dontcare` where only objects are wanted.

    Args:
        path: the ``.txt`` file. An empty file is a frame without objects.
        classes: if given, every ``type`` except ``DontCare`` must be one of them (case-sensitive, as written
            on disk).
        require_score: predictions need the 16th ``score`` column on every line (``DontCare`` lines included:
            every line of a file has the same column count).

    Raises:
        DataFormatError: naming the file, the line and the field, for a missing file, a wrong column count,
            a non-numeric or non-finite field, a non-integer ``occluded``, a negative size of an object, an
            unknown class, or files mixing 15 and 16 columns.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise DataFormatError(path, "file", "an existing KITTI label file", "missing") from None
    except UnicodeDecodeError:
        raise DataFormatError(path, "file", "a text file", "binary content") from None
    lines = text.splitlines()
    fast = _parse_fast(lines)
    if fast is not None:
        names, a, linenos = fast
        ncols_seen = a.shape[1] + 1
        if classes is not None:
            for name, lineno in zip(names, linenos):
                if name not in classes and name != DONTCARE:
                    raise DataFormatError(path, "type", f"one of {list(classes)} (or {DONTCARE})", repr(name),
                                          line=int(lineno))
    else:
        names, a, linenos, ncols_seen = _parse_slow(path, lines, classes)
    if require_score and names and ncols_seen != 16:
        raise DataFormatError(path, "score", "a 16th column (detection score) on every line", "15 columns",
                              line=int(linenos[0]))
    if not names:
        return KittiLabels.empty(with_score=require_score)
    _check_values(path, a, names, linenos)
    return KittiLabels(
        names=tuple(names),
        truncated=a[:, 0],
        occluded=a[:, 1].astype(np.int64),
        alpha=a[:, 2],
        bbox=a[:, 3:7],
        dims_hwl=a[:, 7:10],
        location=a[:, 10:13],
        rotation_y=a[:, 13],
        score=a[:, 14].copy() if ncols_seen == 16 else None,
        lines=np.asarray(linenos, dtype=np.int64),
    )


def _zero(_text: str) -> float:
    return 0.0


def _parse_fast(lines: list[str]) -> tuple[list[str], np.ndarray, np.ndarray] | None:
    """The common case at C speed: every non-blank line has the same 15 or 16 columns and numbers where
    numbers belong. Returns ``(names, (K, n - 1) values, (K,) line numbers)``, or None for anything else
    (:func:`_parse_slow` then parses the file again and names the problem)."""
    first = next((ln.split() for ln in lines if ln.strip()), None)
    if first is None or len(first) not in (15, 16):
        return None
    n = len(first)
    try:  # numpy checks that every row has the same number of columns; the name column is skipped
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            a = np.loadtxt(lines, dtype=np.float64, converters={0: _zero}, ndmin=2, comments=None)
    except ValueError:  # a non-number, or a line with another column count
        return None
    heads = [ln.split(None, 1) for ln in lines]
    names = [h[0] for h in heads if h]
    if a.shape != (len(names), n):
        return None
    if len(names) == len(lines):
        linenos = np.arange(1, len(lines) + 1, dtype=np.int64)
    else:  # blank lines in between
        linenos = np.asarray([i for i, h in enumerate(heads, start=1) if h], dtype=np.int64)
    return names, a[:, 1:], linenos


def _parse_slow(path: Path, lines: list[str], classes: tuple[str, ...] | None):
    """Line by line, raising at the first structural problem: ``(names, values, line numbers, columns)``."""
    names, rows, linenos = [], [], []
    ncols_seen = None
    for lineno, raw in enumerate(lines, start=1):
        parts = raw.split()
        if not parts:
            continue
        n = len(parts)
        if n != ncols_seen:
            if n not in (15, 16):
                raise DataFormatError(path, "columns", f"15 or 16 columns ({LABEL_COLUMNS})", f"{n}", line=lineno)
            if ncols_seen is not None:
                raise DataFormatError(
                    path, "columns", f"the same column count on every line ({ncols_seen})", f"{n}", line=lineno,
                )
            ncols_seen = n
        name = parts[0]
        if classes is not None and name not in classes and name != DONTCARE:
            raise DataFormatError(path, "type", f"one of {list(classes)} (or {DONTCARE})", repr(name),
                                  line=lineno)
        fields = _NUMERIC_FIELDS + ("score",)
        names.append(name)
        rows.append([_parse_float(path, lineno, f, t) for f, t in zip(fields, parts[1:n])])
        linenos.append(lineno)
    a = np.asarray(rows, dtype=np.float64).reshape(len(rows), (ncols_seen or 15) - 1)
    return names, a, np.asarray(linenos, dtype=np.int64), ncols_seen


def _check_values(path: Path, a: np.ndarray, names: list[str], linenos: list[int]) -> None:
    """The value checks of :func:`parse_label_file` on the parsed (K, 14 or 15) array; the first bad line
    (then field) is reported."""
    occ, sizes = a[:, 1], a[:, _SIZE_COLUMNS]
    if np.isfinite(a).all() and (occ == np.trunc(occ)).all() and not (sizes < 0).any():
        return  # the common case, in three array operations
    fields = _NUMERIC_FIELDS + ("score",)
    problems = []  # (row, column, expected)
    bad = ~np.isfinite(a)
    if bad.any():
        r, c = np.argwhere(bad)[0]
        problems.append((r, c, "a finite number"))
    bad = np.isfinite(occ) & (occ != np.trunc(occ))
    if bad.any():
        problems.append((int(np.argmax(bad)), 1, "an integer"))
    objects = np.fromiter((n != DONTCARE for n in names), dtype=bool, count=len(names))
    bad = (sizes < 0) & objects[:, None]
    if bad.any():
        r, c = np.argwhere(bad)[0]
        problems.append((r, c + _SIZE_COLUMNS.start, "a non-negative size"))
    if not problems:
        return
    r, c, expected = min(problems, key=lambda p: (p[0], p[1]))
    r, c = int(r), int(c)
    got = repr(float(a[r, c])) if expected == "a non-negative size" else repr(_raw_field(path, linenos[r], c))
    raise DataFormatError(path, fields[c], expected, got, line=linenos[r])


def _raw_field(path: Path, lineno: int, column: int) -> str:
    """The text of numeric field ``column`` on line ``lineno`` (for error messages)."""
    return path.read_text().splitlines()[lineno - 1].split()[column + 1]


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
