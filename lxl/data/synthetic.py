"""A deterministic synthetic 4D-radar + camera world, written to disk in the real VoD / TJ4DRadSet layouts.

Nothing can be downloaded on our machines, so this generator is the default dataset: the real readers load
its output unchanged. It aims to be a fair, non-trivial world in which both modalities matter:

* **Scene**: a road with sidewalks, building facades, poles and trees; cars, pedestrians and cyclists (plus
  trucks in the TJ4D format, parked bicycles and cyclists' ``rider`` boxes in the VoD format, as VoD
  annotates them) with realistic sizes, yaws and speeds at 2-50 m (VoD) / 2-70 m (TJ4D), non-overlapping,
  mostly inside the camera view. Objects are annotated as the datasets do: within the annotated range and at
  least partly inside the camera view.
* **Camera**: rendered with OpenCV in perspective from the frame's calibration (the real VoD / TJ4DRadSet
  calibration, intrinsics scaled to the output size): sky, ground, lane marks, facades, shaded multi-part
  objects with class-specific appearance, painter's-order occlusion (recorded in the ``occluded`` column),
  lighting ``dark`` / ``standard`` / ``shiny`` (over-exposed) recorded as the frame tag ``lighting``, sensor
  noise. Object sizes vary within each class, so depth is ambiguous from the image alone.
* **4D radar**: points on the surfaces of objects that face the radar, fewer with range and per class (metal
  cars and trucks reflect more than cyclists, and cyclists more than pedestrians), shadowed by nearer objects;
  small range/azimuth noise and large elevation noise; class-dependent RCS; ``v_r`` from object and ego motion
  and ``v_r_compensated`` from object motion alone (plus micro-Doppler on people); five scans accumulated in
  the current frame with ``time`` 0, -1, ..., -4 (objects move between scans); facade, pole and random
  clutter and multipath ghosts.

Determinism: frame ``i`` is generated from ``numpy.random.default_rng([seed, i])`` alone, so the same seed
gives identical bytes, frames can be generated in any order, and an interrupted run resumes where it stopped.
"""

from __future__ import annotations

import functools
import json
import multiprocessing
import os
import stat
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from lxl.data.kitti import format_label_line
from lxl.errors import ForeignFolderError
from lxl.geometry import (
    box_corners,
    boxes_to_image_2d,
    observation_angle,
    project_to_image,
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


@dataclass(frozen=True)
class ClassModel:
    """Size distribution (mean, std of l, w, h), speed, radar return and appearance of one class."""

    lwh_mean: tuple[float, float, float]
    lwh_std: tuple[float, float, float]
    p_moving: float
    speed: tuple[float, float]
    radar_amp: float  # expected points per scan at close range
    radar_r0: float  # range (m) at which the expected count halves
    rcs: tuple[float, float]  # dBsm mean, std
    micro_doppler: float  # extra v_r noise std (m/s)
    weight: float  # sampling weight per frame


CLASSES: dict[str, ClassModel] = {
    "Car": ClassModel((4.25, 1.80, 1.55), (0.35, 0.10, 0.12), 0.55, (2.0, 12.0), 11.0, 13.0, (9.0, 5.0), 0.05, 0.42),
    "Pedestrian": ClassModel(
        (0.65, 0.60, 1.72), (0.12, 0.08, 0.10), 0.7, (0.5, 1.8), 3.0, 10.0, (-6.0, 4.0), 0.5, 0.30
    ),
    "Cyclist": ClassModel((1.85, 0.70, 1.70), (0.15, 0.08, 0.10), 0.9, (2.0, 7.0), 5.0, 11.0, (-1.0, 4.0), 0.4, 0.28),
    "Truck": ClassModel((8.50, 2.45, 3.10), (1.40, 0.10, 0.35), 0.5, (2.0, 10.0), 18.0, 15.0, (15.0, 5.0), 0.05, 0.12),
}
BICYCLE = ClassModel((1.75, 0.60, 1.10), (0.10, 0.05, 0.05), 0.0, (0.0, 0.0), 1.5, 9.0, (-4.0, 4.0), 0.0, 0.0)


@dataclass(frozen=True)
class SynthConfig:
    """Arguments of one generated dataset (written to ``synth_manifest.json``)."""

    frames: int = 300
    seed: int = 0
    format: str = "vod"
    image_size: tuple[int, int] = (484, 304)
    val_fraction: float = 0.25
    jpeg_quality: int = 92
    version: int = 2  # bump when the generator's output changes

    @property
    def native_size(self) -> tuple[int, int]:
        return VOD_NATIVE_SIZE if self.format == "vod" else TJ4D_NATIVE_SIZE

    @property
    def max_range(self) -> float:
        return 50.0 if self.format == "vod" else 70.0

    @property
    def id_digits(self) -> int:
        return 5 if self.format == "vod" else 6

    def calibration(self) -> tuple[np.ndarray, np.ndarray]:
        """(img_T_cam (3, 4), cam_T_radar (4, 4)) with the intrinsics scaled to ``image_size``."""
        p2 = (VOD_P2 if self.format == "vod" else TJ4D_P2).copy()
        w, h = self.image_size
        nw, nh = self.native_size
        p2[0] *= w / nw
        p2[1] *= h / nh
        return p2, (VOD_CAM_T_RADAR if self.format == "vod" else TJ4D_CAM_T_RADAR).copy()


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
    extra_labels: list = field(default_factory=list)  # e.g. the rider box of a cyclist


@dataclass
class Scene:
    ground_z: float
    road_half: float
    walk: float
    ego_speed: float
    lighting: str
    objects: list
    poles: np.ndarray  # (M, 3) x, y, radius
    buildings: list  # (side, x0, x1, height, colour)


# ------------------------------------------------------------------------------------------------ scene ---


def _sample_scene(rng: np.random.Generator, cfg: SynthConfig) -> Scene:
    ground_z = -0.35 + rng.normal(0, 0.05) if cfg.format == "vod" else -1.75 + rng.normal(0, 0.08)
    road_half = rng.uniform(3.5, 7.5)
    walk = rng.uniform(2.0, 4.0)
    lighting = rng.choice(["dark", "standard", "shiny"], p=[0.15, 0.6, 0.25])
    ego_speed = 0.0 if rng.random() < 0.2 else rng.uniform(2.0, 12.0)
    names = [n for n in CLASSES if cfg.format == "tj4d" or n != "Truck"]
    weights = np.array([CLASSES[n].weight for n in names])
    n_obj = int(rng.integers(3, 13))
    objects: list[SceneObject] = []
    discs: list[tuple[float, float, float]] = []

    def free(x, y, rad):
        return all((x - a) ** 2 + (y - b) ** 2 > (rad + c + 0.3) ** 2 for a, b, c in discs)

    def place(name: str, model: ClassModel, label: bool, max_range: float) -> SceneObject | None:
        l, w, h = np.maximum(rng.normal(model.lwh_mean, model.lwh_std), 0.3)
        for _ in range(30):
            x = rng.uniform(2.0, max_range)
            side = rng.choice([-1.0, 1.0])
            if name in ("Car", "Truck"):  # on the road
                y = rng.uniform(-1, 1) * max(road_half - w / 2 - 0.2, 0.1)
            elif name == "Cyclist":  # near the road edge
                y = side * rng.uniform(max(road_half - 2.5, 0.0), road_half - 0.4)
            elif name == "Pedestrian" and rng.random() < 0.35:  # crossing
                y = rng.uniform(-road_half, road_half)
            else:  # pedestrians and parked bicycles on the sidewalks
                y = side * (road_half + rng.uniform(0.3, walk - 0.3))
            if np.hypot(x, y) > max_range or not free(x, y, 0.5 * np.hypot(l, w)):
                continue
            along = rng.random() < 0.75 and name != "Pedestrian"
            yaw = (rng.choice([0.0, np.pi]) + rng.normal(0, 0.15)) if along else rng.uniform(-np.pi, np.pi)
            moving = rng.random() < model.p_moving
            speed = rng.uniform(*model.speed) if moving else 0.0
            vel = speed * np.array([np.cos(yaw), np.sin(yaw)])
            box = np.array([x, y, ground_z + h / 2, l, w, h, (yaw + np.pi) % (2 * np.pi) - np.pi])
            discs.append((x, y, 0.5 * np.hypot(l, w)))
            hue = tuple(int(c) for c in rng.integers(30, 230, 3))
            hue2 = tuple(int(c) for c in rng.integers(20, 200, 3))
            return SceneObject(name, box, vel, model, hue, hue2, label)
        return None

    for _ in range(n_obj):
        name = str(rng.choice(names, p=weights / weights.sum()))
        obj = place(name, CLASSES[name], True, cfg.max_range)
        if obj is None:
            continue
        if name == "Cyclist" and cfg.format == "vod":
            # VoD annotates the person on a bicycle separately as 'rider' (a box over the upper body).
            b = obj.box
            rh = b[5] * 0.92
            rider = np.array([b[0], b[1], ground_z + 0.25 + rh / 2, 0.8, b[4] * 0.95, rh, b[6]])
            obj.extra_labels.append(("rider", rider))
        objects.append(obj)
    if cfg.format == "vod":
        for _ in range(int(rng.integers(0, 3))):
            obj = place("bicycle", BICYCLE, True, cfg.max_range)
            if obj is not None:
                obj.velocity[:] = 0
                objects.append(obj)
    n_poles = int(rng.integers(3, 9))
    side = rng.choice([-1.0, 1.0], n_poles)
    poles = np.column_stack([
        rng.uniform(3, 70, n_poles), side * (road_half + rng.uniform(0.3, walk - 0.3, n_poles)),
        rng.choice([0.08, 0.35], n_poles),  # thin pole or tree trunk
    ])
    keep = [i for i in range(n_poles) if free(poles[i, 0], poles[i, 1], 0.5)]
    buildings = []
    for s in (-1.0, 1.0):
        x = rng.uniform(-2, 4)
        while x < 130:
            length = rng.uniform(8, 25)
            buildings.append((s, x, x + length, rng.uniform(6, 16), tuple(int(c) for c in rng.integers(60, 200, 3))))
            x += length + rng.uniform(0, 4)
    return Scene(ground_z, road_half, walk, ego_speed, str(lighting), objects, poles[keep], buildings)


# ---------------------------------------------------------------------------------------------- camera ---


_LIGHT = np.array([0.35, 0.45, 0.82]) / np.linalg.norm([0.35, 0.45, 0.82])


def _cuboid_faces(box: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """(corners (4, 3), outward normal (3,)) of the 6 faces of a radar box."""
    c = box_corners(box[None])[0]
    faces = [(0, 1, 2, 3), (4, 5, 6, 7), (0, 3, 7, 4), (1, 2, 6, 5), (0, 1, 5, 4), (3, 2, 6, 7)]
    out = []
    centre = box[:3]
    for f in faces:
        q = c[list(f)]
        n = np.cross(q[1] - q[0], q[2] - q[0])
        n /= np.linalg.norm(n) + 1e-12
        if np.dot(n, q.mean(0) - centre) < 0:
            n = -n
        out.append((q, n))
    return out


class _Canvas:
    """Draws radar-frame geometry into an image (and an object-id buffer) through the calibration."""

    def __init__(self, image: np.ndarray | None, img_T_cam: np.ndarray, cam_T_radar: np.ndarray,
                 size: tuple[int, int] | None = None) -> None:
        self.image = image  # None: only masks / ids are drawn
        self.ids = np.zeros(image.shape[:2] if image is not None else size[::-1], np.int32)
        self.p2, self.t = img_T_cam, cam_T_radar
        self.cam_pos = np.linalg.inv(cam_T_radar)[:3, 3]
        self.lights: list[tuple[np.ndarray, tuple]] = []  # emitters, drawn after the exposure is applied

    def poly(self, pts: np.ndarray, colour, obj_id: int = 0, mask: np.ndarray | None = None) -> None:
        uv, d = project_to_image(pts, self.p2, self.t)
        if np.any(d < 0.3):
            return
        q = np.round(uv * 16).astype(np.int32)  # 4 fractional bits for sub-pixel accuracy
        if self.image is not None:
            cv2.fillConvexPoly(self.image, q, colour, lineType=cv2.LINE_AA, shift=4)
        if obj_id:
            cv2.fillConvexPoly(self.ids, q, obj_id, shift=4)
        if mask is not None:
            cv2.fillConvexPoly(mask, q, 1, shift=4)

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
    elif o.name == "Pedestrian":
        cv.cuboid(_part(b, 0.0, 0.55, 0.0, 0.48, 0.55), o.colour2, obj_id, mask)  # legs
        cv.cuboid(_part(b, 0.0, 0.75, 0.48, 0.86), o.colour, obj_id, mask)  # torso
        cv.cuboid(_part(b, 0.0, 0.4, 0.86, 1.0, 0.4), (120, 160, 205), obj_id, mask)  # head (skin, BGR)
    else:  # Cyclist, bicycle
        for s_al in (0.33, -0.33):
            c = np.array([x, y, bottom + 0.34]) + s_al * l * fwd
            cv.wheel(c, yaw, 0.34, (25, 25, 25), obj_id, mask)
        cv.cuboid(_part(b, 0.0, 0.7, 0.3, 0.55 if o.name == "Cyclist" else 0.85, 0.2), (90, 90, 100), obj_id, mask)
        if o.name == "Cyclist":
            cv.cuboid(_part(b, -0.05, 0.3, 0.35, 0.62, 0.8), o.colour2, obj_id, mask)  # legs
            cv.cuboid(_part(b, 0.0, 0.35, 0.62, 0.88, 0.85), o.colour, obj_id, mask)  # torso
            cv.cuboid(_part(b, 0.02, 0.2, 0.88, 1.0, 0.45), (120, 160, 205), obj_id, mask)  # head


def _render(scene: Scene, cfg: SynthConfig, rng: np.random.Generator) -> tuple[np.ndarray, list[float]]:
    """Render the frame; returns the BGR image and the visible fraction of every object."""
    w, h = cfg.image_size
    p2, t = cfg.calibration()
    img = np.zeros((h, w, 3), np.float32)
    # sky gradient
    sky_top, sky_bottom = np.array([200, 140, 90], np.float32), np.array([235, 215, 200], np.float32)
    a = np.linspace(0, 1, h, dtype=np.float32)[:, None, None]
    img[:] = sky_top * (1 - a) + sky_bottom * a
    cv = _Canvas(img, p2, t)
    gz = scene.ground_z
    far = 400.0
    cv.poly(np.array([[0.5, -far, gz], [far, -far, gz], [far, far, gz], [0.5, far, gz]]), (95, 115, 100))
    rh, wk = scene.road_half, scene.walk
    cv.poly(np.array([[0.5, -rh, gz], [far, -rh, gz], [far, rh, gz], [0.5, rh, gz]]), (80, 80, 82))
    for s in (-1, 1):
        y0, y1 = s * rh, s * (rh + wk)
        cv.poly(np.array([[0.5, y0, gz], [far, y0, gz], [far, y1, gz], [0.5, y1, gz]]), (150, 150, 155))
    for x0 in np.arange(1.0, 120.0, 6.0):  # dashed centre line
        cv.poly(np.array([[x0, -0.08, gz], [x0 + 3, -0.08, gz], [x0 + 3, 0.08, gz], [x0, 0.08, gz]]), (235, 235, 235))
    # buildings, far ones first
    for s, x0, x1, bh, col in sorted(scene.buildings, key=lambda b: -b[1]):
        yb = s * (rh + wk)
        cv.poly(np.array([[x0, yb, gz], [x1, yb, gz], [x1, yb, gz + bh], [x0, yb, gz + bh]]), col)
        for xw in np.arange(x0 + 1.0, x1 - 1.0, 2.5):
            for zw in np.arange(gz + 1.5, gz + bh - 1.0, 3.0):
                cv.poly(np.array([[xw, yb, zw], [xw + 1.2, yb, zw], [xw + 1.2, yb, zw + 1.4], [xw, yb, zw + 1.4]]),
                        (70, 60, 50) if scene.lighting != "dark" else (120, 200, 230))
    # poles / trees and objects in painter's order (far to near from the camera)
    items = [("pole", p) for p in scene.poles] + [("obj", i) for i in range(len(scene.objects))]

    def dist(item):
        kind, v = item
        xy = v[:2] if kind == "pole" else scene.objects[v].box[:2]
        return -np.hypot(xy[0] - cv.cam_pos[0], xy[1] - cv.cam_pos[1])

    for kind, v in sorted(items, key=dist):
        if kind == "pole":
            x, y, r = v
            hgt = 6.0 if r < 0.2 else 3.0
            trunk = (110, 110, 115) if r < 0.2 else (40, 60, 90)
            cv.cuboid(np.array([x, y, gz + hgt / 2, 2 * r, 2 * r, hgt, 0.0]), trunk)
            if r >= 0.2:
                cv.cuboid(np.array([x, y, gz + 4.2, 2.6, 2.6, 2.8, 0.3]), (40, 120, 50))
        else:
            _draw_object(cv, scene.objects[v], v + 1, lighting=scene.lighting)
    # visible fraction of each object from the id buffer vs its own full silhouette
    visible = []
    for i, o in enumerate(scene.objects):
        m = np.zeros((h, w), np.uint8)
        solo = _Canvas(None, p2, t, size=(w, h))
        _draw_object(solo, o, 0, mask=m)
        full = int(m.sum())
        visible.append(float((cv.ids == i + 1).sum()) / full if full else 0.0)
    # lighting and sensor
    noise_lo = cv2.resize(rng.standard_normal((max(h // 16, 2), max(w // 16, 2)), dtype=np.float32), (w, h))
    img += noise_lo[..., None] * np.float32(8.0)
    scale = max(w / 484.0, 1.0)  # blur radii follow the resolution

    def sensor_noise(sigma: float) -> np.ndarray:
        # a random 128 x 128 tile of per-pixel noise, tiled from a random offset (cheap at full resolution)
        tile = rng.standard_normal((128, 128, 3), dtype=np.float32) * np.float32(sigma)
        reps = (-(-h // 128) + 1, -(-w // 128) + 1, 1)
        oy, ox = (int(v) for v in rng.integers(0, 128, 2))
        return np.tile(tile, reps)[oy:oy + h, ox:ox + w]

    if scene.lighting == "dark":
        img = img * np.float32(rng.uniform(0.18, 0.3)) + np.array([12.0, 4.0, 0.0], np.float32)
        cv.image = img
        for pts, col in cv.lights:  # lights keep their brightness at night
            cv.poly(pts, col)
        img = cv.image + sensor_noise(7.0)
    elif scene.lighting == "shiny":
        img = img * np.float32(rng.uniform(1.3, 1.7)) + np.float32(25.0)
        small = cv2.resize(np.clip(img - 200.0, 0, 1e4), (max(w // 4, 1), max(h // 4, 1)), interpolation=cv2.INTER_AREA)
        bloom = cv2.resize(cv2.GaussianBlur(small, (0, 0), 2.0 * scale), (w, h))  # sigma 8 px at 484 wide
        img = img + np.float32(0.6) * bloom
        img += sensor_noise(3.0)
    else:
        img = img * np.float32(rng.uniform(0.85, 1.12))
        img += sensor_noise(3.0)
    out = np.clip(img, 0, 255).astype(np.uint8)
    return cv2.GaussianBlur(out, (0, 0), 0.6 * scale), visible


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
    box[:2] = centre_xy
    r = float(np.hypot(*centre_xy))
    lam = scale * o.model.radar_amp / (1.0 + (r / o.model.radar_r0) ** 2)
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


def _shadowed(points: np.ndarray, scene: Scene, positions: np.ndarray, own: np.ndarray) -> np.ndarray:
    """(n,) bool: a point lies behind (in azimuth and range) another object at that scan."""
    az = np.arctan2(points[:, 1], points[:, 0])
    rng_ = np.hypot(points[:, 0], points[:, 1])
    out = np.zeros(len(points), bool)
    for j, o in enumerate(scene.objects):
        box = o.box.copy()
        box[:2] = positions[j]
        c = box_corners(box[None])[0, :4, :2]
        caz = np.arctan2(c[:, 1], c[:, 0])
        cr = np.hypot(c[:, 0], c[:, 1])
        inside = (az >= caz.min()) & (az <= caz.max()) & (rng_ > cr.max() + 0.2) & (own != j)
        out |= inside
    return out


def _radar_scans(scene: Scene, cfg: SynthConfig, rng: np.random.Generator) -> np.ndarray:
    """All scans of the frame in the current frame's coordinates: (N, 7) [x y z rcs v_r v_r_comp time]."""
    gz = scene.ground_z
    ego = np.array([scene.ego_speed, 0.0, 0.0])
    density = 1.0 if cfg.format == "vod" else 3.0  # TJ4DRadSet frames are denser single scans
    n_scans = N_SCANS if cfg.format == "vod" else 1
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
        rcs_m = np.array([o.model.rcs for o in scene.objects]).reshape(-1, 2)
        rcs = rng.normal(rcs_m[own_a, 0], rcs_m[own_a, 1]) if len(own_a) else np.zeros(0)
        # multipath ghosts of object points: farther along (almost) the same ray, same Doppler, weak
        g = rng.random(len(p_obj)) < 0.07
        ghosts = p_obj[g] * rng.uniform(1.3, 2.0, (int(g.sum()), 1))
        ghosts = _spherical_noise(ghosts, rng)
        gv = v_comp[g]
        grcs = rng.normal(-18, 4, len(ghosts))
        # clutter: facades, poles and trees, random ground returns
        n_wall = int(rng.poisson(50 * density))
        side = rng.choice([-1.0, 1.0], n_wall)
        wall_y = side * (scene.road_half + scene.walk + rng.normal(0, 0.15, n_wall))
        wall = np.column_stack([rng.uniform(1, 90, n_wall), wall_y,
                                gz + rng.uniform(0, 6, n_wall)])
        poles = scene.poles
        n_pole = int(rng.poisson(4 * len(poles) * density)) if len(poles) else 0
        pi = rng.integers(0, max(len(poles), 1), n_pole)
        pole_pts = (np.column_stack([poles[pi, 0], poles[pi, 1], gz + rng.uniform(0.2, 4.0, n_pole)])
                    if n_pole else np.zeros((0, 3)))
        n_rand = int(rng.poisson(60 * density))
        r = rng.uniform(2, 95, n_rand)
        az = np.radians(rng.uniform(-60, 60, n_rand))
        rand = np.column_stack([r * np.cos(az), r * np.sin(az), gz + rng.uniform(-0.3, 3.5, n_rand)])
        clutter = _spherical_noise(np.concatenate([wall, pole_pts, rand]), rng)
        c_rcs = np.concatenate(
            [rng.normal(-10, 7, len(wall)), rng.normal(2, 5, len(pole_pts)), rng.normal(-16, 8, n_rand)]
        )
        c_v = rng.normal(0, 0.06, len(clutter))
        allp = np.concatenate([p_obj, ghosts, clutter])
        v_comp_all = np.concatenate([v_comp, gv, c_v])
        u_all = allp / np.maximum(np.linalg.norm(allp, axis=1, keepdims=True), 1e-6)
        v_r = v_comp_all - u_all @ ego  # relative radial velocity: object motion minus ego motion
        rcs_all = np.concatenate([rcs, grcs, c_rcs])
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
    p2, t = cfg.calibration()
    w, h = cfg.image_size
    lines = []
    for o, vis in zip(scene.objects, visible):
        entries = [(o.name, o.box)] + o.extra_labels
        for name, box in entries:
            raw2d = boxes_to_image_2d(box[None], p2, t, None)[0]
            in_view = raw2d[2] > 0 and raw2d[0] < w and raw2d[3] > 0 and raw2d[1] < h
            if not in_view or np.hypot(box[0], box[1]) > cfg.max_range:
                continue
            loc, hwl, ry = radar_to_camera_boxes(box[None], t)
            occ = _occlusion_level(vis, cfg.format)
            if cfg.format == "vod":
                b2d = boxes_to_image_2d(box[None], p2, t, (w, h))[0]
                alpha = float(observation_angle(loc, ry)[0])
                lines.append(format_label_line(name, 0, occ, alpha, b2d, hwl[0], loc[0], float(ry[0])) + " 1")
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
    """Where the generator writes each file (the real layouts)."""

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

    def dirs(self) -> list[Path]:
        d = [self.split_dir, self.calib, self.image, self.label, self.tags]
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
                 self.tags / f"{fid}.json"]
        for base in self.radar.values():
            files.append(base / "velodyne" / f"{fid}.bin")
        return files


def generate_frame(cfg: SynthConfig, index: int) -> dict[str, bytes | np.ndarray | str]:
    """Everything of frame ``index`` in memory: image bytes, points, label text, calib text, tags."""
    rng = np.random.default_rng([cfg.seed, index])
    scene = _sample_scene(rng, cfg)
    image, visible = _render(scene, cfg, rng)
    points = _radar_scans(scene, cfg, rng)
    if cfg.format == "vod":
        ok, enc = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, cfg.jpeg_quality])
    else:
        ok, enc = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, 3])
    assert ok, "OpenCV failed to encode a synthetic image"
    labels = _labels(scene, visible, cfg)
    return {
        "image": enc.tobytes(),
        "points": points if cfg.format == "vod" else _tj4d_points(points, rng),
        "label": "\n".join(labels) + ("\n" if labels else ""),
        "calib": _calib_text(cfg),
        "tags": json.dumps({"lighting": scene.lighting, "ego_speed": f"{scene.ego_speed:.2f}"}, sort_keys=True),
        "ego_speed": scene.ego_speed,
    }


def _pose_json(cfg: SynthConfig, index: int, ego_x: float) -> str:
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
    if layout.pose:
        write_bytes_atomic(layout.pose / f"{fid}.json", _pose_json(cfg, i, 5.0 * (i + 1)).encode())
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


def _manifest_params(cfg: SynthConfig) -> dict:
    return json.loads(json.dumps(asdict(cfg), sort_keys=True))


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
        want = _manifest_params(cfg)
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
    if cfg.format not in ("vod", "tj4d"):
        raise ValueError(f"format {cfg.format!r} unknown; expected 'vod' or 'tj4d'")
    if cfg.frames < 1:
        raise ValueError(f"frames must be >= 1, got {cfg.frames}")
    root = Path(root)
    layout = _Layout(root, cfg.format)
    manifest = root / MANIFEST
    if not check_output_folder(root, cfg):
        root.mkdir(parents=True, exist_ok=True)
        write_bytes_atomic(manifest, (json.dumps(asdict(cfg), sort_keys=True) + "\n").encode())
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
    else:  # frames are independent (seeded by index), so the bytes do not depend on the worker count
        with multiprocessing.get_context("spawn").Pool(workers) as pool:
            for _ in pool.imap_unordered(functools.partial(_write_frame, root, cfg), todo):
                bar.update()
    bar.close()
    n_val = int(round(cfg.frames * cfg.val_fraction)) if cfg.frames > 1 else 0
    n_train = cfg.frames - n_val
    train, val = ids[:n_train], ids[n_train:] or ids[-1:]
    write_bytes_atomic(layout.split_dir / "train.txt", ("\n".join(train) + "\n").encode())
    write_bytes_atomic(layout.split_dir / "val.txt", ("\n".join(val) + "\n").encode())
    write_bytes_atomic(layout.split_dir / "test.txt", b"")
    return root
