"""The one calibration cache of the view transforms: per-camera entries (bounded, least recently used evicted) and
the last batch assembled from them.

What a lift precomputes from a calibration (the sampling family's look-up table, :mod:`lxl.view_transform.fast_lift`;
``lss_splat``'s frustum geometry) depends only on each camera's ``img_T_radar`` and on a *setting* (grid, image and
level shapes, strides, precision, ...), never on the frame's features. :class:`CalibrationCache` keeps one entry per
(setting, camera) and, per *slot* (e.g. the number of output branches of the look-up table), the last batch built
from them, so a batch whose frames share a calibration builds it once and a batch of known cameras in another order
only re-assembles.

Keys are the exact float64 values of each camera's matrix plus the setting plus the device, so any change
recomputes. Building the key copies the (B, N, 4, 4) matrices to the CPU (a sync on CUDA; 16 numbers per camera).
Entries are built with autograd off and outside inference mode (normal tensors, so an entry cached during evaluation
serves training too).
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable, Hashable, Sequence
from typing import Any

import torch


class CalibrationCache:
    """Per-camera entries of a calibration and the last batch per slot.

    Args:
        max_cameras: per-camera entries kept (``cache_size`` of the plugin's YAML).

    Attributes:
        camera_builds: how many camera entries were computed (for tests and benchmarks).
        batch_builds: how many batch entries were assembled.
    """

    def __init__(self, max_cameras: int) -> None:
        self.max_cameras = int(max_cameras)
        self._cameras: OrderedDict[tuple, Any] = OrderedDict()
        self._batches: dict[Hashable, tuple[tuple, Any]] = {}
        self.camera_builds = 0
        self.batch_builds = 0

    def clear(self) -> None:
        self._cameras.clear()
        self._batches.clear()

    def __deepcopy__(self, memo):  # a copied module (e.g. ``.double()`` in tests) starts with an empty cache
        return CalibrationCache(self.max_cameras)

    def get(self, img_T_radar: torch.Tensor, setting: tuple, camera: Callable[[torch.Tensor], Any],
            combine: Callable[[Sequence[Any], int, int], Any], slot: Hashable = None) -> Any:
        """The batch entry for these calibrations; computed only on a miss.

        Args:
            img_T_radar: (B, N, 4, 4) calibrations, camera ``b * N + n``.
            setting: hashable description of everything else the entries depend on (the device is added here).
            camera: ``camera((4, 4) img_T_radar) -> entry`` of one camera.
            combine: ``combine(entries of the B*N cameras, B, N) -> batch entry``.
            slot: batch entries of different slots (e.g. branch counts) are kept side by side.
        """
        b, n = img_T_radar.shape[:2]
        setting = (*setting, str(img_T_radar.device))
        mats = img_T_radar.detach().to("cpu", torch.float64).reshape(b * n, 16)  # (B, N, 4, 4) -> (B*N, 16)
        cam_keys = tuple(m.numpy().tobytes() for m in mats)
        key = (setting, b, n, cam_keys)
        hit = self._batches.get(slot)
        if hit is not None and hit[0] == key:
            return hit[1]
        with torch.inference_mode(False), torch.no_grad():
            mats = img_T_radar.detach().clone().reshape(b * n, 4, 4)  # (B, N, 4, 4) -> (B*N, 4, 4)
            entries = [self._camera(setting, ck, t, camera) for ck, t in zip(cam_keys, mats)]
            batch = combine(entries, b, n)
        self._batches[slot] = (key, batch)
        self.batch_builds += 1
        return batch

    def _camera(self, setting: tuple, cam_key: bytes, t: torch.Tensor, camera: Callable) -> Any:
        """One camera's entry, with the least-recently-used bookkeeping."""
        ckey = (setting, cam_key)
        entry = self._cameras.get(ckey)
        if entry is not None:
            self._cameras.move_to_end(ckey)
            return entry
        entry = camera(t)
        self.camera_builds += 1
        self._cameras[ckey] = entry
        while len(self._cameras) > self.max_cameras:
            self._cameras.popitem(last=False)
        return entry


__all__ = ["CalibrationCache"]
