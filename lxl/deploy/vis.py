"""``lxl-predict``'s picture of a frame: the camera image with the projected 3-D boxes (class colour, ``class
score`` label) beside the bird's-eye view of the point-cloud range with the radar points, the boxes, the ego
vehicle, metre axes (x forward, up the picture; y to the left) and a legend of the classes, the ground truth and the
score threshold. Ground truth (when the frame has labels) is drawn thin and grey in both views."""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from lxl.geometry import box_corners, project_to_image
from lxl.types import Sample

#: BGR colour of each class (others get grey-blue)
CLASS_BGR = {"Car": (255, 120, 0), "Pedestrian": (60, 60, 230), "Cyclist": (40, 170, 40), "Truck": (170, 0, 170),
             "Other": (0, 160, 200)}
OTHER_BGR = (150, 110, 90)
GT_BGR = (150, 150, 150)
EDGES = [(0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4), (0, 4), (1, 5), (2, 6), (3, 7)]
FONT = cv2.FONT_HERSHEY_SIMPLEX


def colour_of(name: str) -> tuple[int, int, int]:
    return CLASS_BGR.get(name, OTHER_BGR)


def _kept(boxes, scores, names, min_score: float):
    boxes = np.asarray(boxes, np.float64).reshape(-1, 7)
    scores = np.asarray(scores, np.float64).reshape(-1)
    keep = scores >= min_score
    return boxes[keep], scores[keep], [n for n, k in zip(names, keep) if k]


def image_view(sample: Sample, boxes, scores, names: Sequence[str], min_score: float, width: int = 968) -> np.ndarray:
    """The camera image, ``width`` pixels wide, with GT (grey) and the detections at or above ``min_score``."""
    img = sample.image.copy()
    scale = width / img.shape[1]
    img = cv2.resize(img, (width, max(int(round(img.shape[0] * scale)), 1)), interpolation=cv2.INTER_AREA)
    k = np.asarray(sample.img_T_cam, np.float64).copy()
    k[:2] *= scale  # the intrinsics of the resized picture

    _draw_boxes(img, k, sample, sample.boxes, [GT_BGR] * len(sample.boxes), 1)
    b, s, n = _kept(boxes, scores, names, min_score)
    for name, score, top in zip(n, s, _draw_boxes(img, k, sample, b, [colour_of(v) for v in n], 2)):
        if top is not None:
            _label(img, f"{name} {score:.2f}", (int(top[0]), int(top[1]) - 4), colour_of(name))
    return img


def _draw_boxes(img, k, sample: Sample, boxes, colours, thick: int) -> list:
    """Draw the boxes' edges through intrinsics ``k``; each box's topmost corner (None: behind the camera)."""
    tops = []
    for c, col in zip(box_corners(boxes), colours):
        uv, d = project_to_image(c, k, sample.cam_T_radar)
        if np.any(d <= 0.1):
            tops.append(None)
            continue
        for i, j in EDGES:
            cv2.line(img, tuple(int(v) for v in uv[i]), tuple(int(v) for v in uv[j]), col, thick, cv2.LINE_AA)
        tops.append(uv[np.argmin(uv[:, 1])])
    return tops


def _label(img, text: str, org: tuple[int, int], colour, scale: float = 0.45) -> None:
    (tw, th), base = cv2.getTextSize(text, FONT, scale, 1)
    x, y = max(org[0], 0), max(org[1], th + 2)
    cv2.rectangle(img, (x, y - th - 2), (x + tw + 2, y + base), colour, -1)
    cv2.putText(img, text, (x + 1, y - 1), FONT, scale, (255, 255, 255), 1, cv2.LINE_AA)


def bev_view(sample: Sample, boxes, scores, names: Sequence[str], pcr: Sequence[float], min_score: float,
             height: int) -> np.ndarray:
    """The BEV of the point-cloud range ``pcr``, ``height`` pixels tall, with metre ticks on both axes."""
    x0, y0, _, x1, y1, _ = (float(v) for v in pcr)
    margin = 38  # room for the tick labels (left, bottom)
    ppm = (height - margin - 8) / (x1 - x0)  # pixels per metre
    w = int(round((y1 - y0) * ppm)) + margin + 8
    img = np.full((height, w, 3), 255, np.uint8)

    def px(xy):  # radar (x, y) -> (col, row): +x up, +y left
        xy = np.asarray(xy, np.float64)
        return np.stack([margin + (y1 - xy[..., 1]) * ppm, 8 + (x1 - xy[..., 0]) * ppm], -1)

    step = 5.0 if x1 - x0 <= 40 else 10.0
    for xv in np.arange(np.ceil(x0 / step) * step, x1 + 1e-6, step):  # x ticks (forward), grid lines
        r = int(px([xv, y1])[1])
        cv2.line(img, (margin, r), (w - 8, r), (235, 235, 235), 1)
        cv2.putText(img, f"{xv:g}", (2, r + 4), FONT, 0.38, (60, 60, 60), 1, cv2.LINE_AA)
    for yv in np.arange(np.ceil(y0 / step) * step, y1 + 1e-6, step):  # y ticks (left), grid lines
        c = int(px([x1, yv])[0])
        cv2.line(img, (c, 8), (c, height - margin), (235, 235, 235), 1)
        cv2.putText(img, f"{yv:g}", (c - 8, height - margin + 14), FONT, 0.38, (60, 60, 60), 1, cv2.LINE_AA)
    cv2.putText(img, "x [m]", (2, height - 6), FONT, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, "y [m] (left +)", (w // 2 - 40, height - 6), FONT, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.rectangle(img, (margin, 8), (w - 8, height - margin), (0, 0, 0), 1)
    pts = px(np.asarray(sample.points)[:, :2]).astype(int)
    ok = (pts[:, 0] >= margin) & (pts[:, 0] < w - 8) & (pts[:, 1] >= 8) & (pts[:, 1] < height - margin)
    for c, r in pts[ok]:
        cv2.circle(img, (int(c), int(r)), 1, (110, 110, 110), -1)

    def poly(bxs, colours, thick):
        for c, col in zip(box_corners(bxs)[:, :4, :2], colours):
            q = px(c).astype(np.int32)
            cv2.polylines(img, [q], True, col, thick, cv2.LINE_AA)
            cv2.circle(img, tuple(int(v) for v in px((c[0] + c[3]) / 2)), 2, col, -1)  # heading edge

    poly(sample.boxes, [GT_BGR] * len(sample.boxes), 1)
    b, s, n = _kept(boxes, scores, names, min_score)
    poly(b, [colour_of(v) for v in n], 2)
    ego = px(np.array([[x0 + 1.5, 0.0], [x0, 0.8], [x0, -0.8]]))
    cv2.fillConvexPoly(img, np.clip(ego, 0, [w - 1, height - 1]).astype(np.int32), (0, 0, 255))
    return img


def legend(classes: Sequence[str], min_score: float, width: int, title: str = "") -> np.ndarray:
    """One strip: each class's colour, the ground truth's, and the score threshold of the drawn detections."""
    img = np.full((26, width, 3), 255, np.uint8)
    x = 6
    for name, col in [*((c, colour_of(c)) for c in classes), ("ground truth", GT_BGR)]:
        cv2.rectangle(img, (x, 7), (x + 14, 19), col, -1)
        cv2.putText(img, name, (x + 18, 18), FONT, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
        x += 26 + cv2.getTextSize(name, FONT, 0.45, 1)[0][0]
    text = f"detections with score >= {min_score:g}" + (f"  |  {title}" if title else "")
    cv2.putText(img, text, (x + 10, 18), FONT, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    return img


def frame_picture(sample: Sample, boxes, scores, names: Sequence[str], pcr: Sequence[float],
                  classes: Sequence[str], min_score: float = 0.3, title: str = "") -> np.ndarray:
    """The whole picture (BGR uint8): image view (when the frame has an image) | BEV, legend below."""
    if sample.image is not None:
        left = image_view(sample, boxes, scores, names, min_score)
        right = bev_view(sample, boxes, scores, names, pcr, min_score, max(left.shape[0], 360))
        if right.shape[0] > left.shape[0]:
            left = np.vstack([left, np.full((right.shape[0] - left.shape[0], left.shape[1], 3), 255, np.uint8)])
        body = np.hstack([left, right])
    else:
        body = bev_view(sample, boxes, scores, names, pcr, min_score, 640)
    return np.vstack([body, legend(classes, min_score, body.shape[1], title)])
