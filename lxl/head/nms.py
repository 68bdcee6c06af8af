"""Circle NMS on BEV centres (CenterPoint; mmdet3d ``circle_nms`` semantics), in plain torch.

CenterPoint (Yin et al., CVPR 2021) suppresses duplicates by centre distance instead of box IoU. LXL uses
it per task with thresholds 4 / 0.3 / 0.85 (Car / Pedestrian / Cyclist; 12 for TJ4DRadSet trucks). As in
mmdet3d, the threshold is compared with the **squared** centre distance ``dx**2 + dy**2``: "4" keeps cars
whose centres are more than 2 m apart (``docs/model.md`` §7.5).

Input (N, 2) centres and (N,) scores -> (M,) kept indices, best score first. Differs from IoU NMS by
ignoring box size and yaw entirely.
"""

from __future__ import annotations

import torch
from torch import Tensor


def circle_nms(centres: Tensor, scores: Tensor, sq_dist_threshold: float, post_max_size: int | None = 83) -> Tensor:
    """Greedy NMS on BEV centre distance.

    Candidates are visited in descending score order (stable for ties); a candidate is kept unless an
    already kept one lies at squared distance ``<= sq_dist_threshold``. The pairwise squared-distance matrix
    is built in one shot on the input device; the greedy pass then loops over the *kept* items only.

    Args:
        centres: (N, 2) BEV ``(x, y)`` centres in metres.
        scores: (N,) scores.
        sq_dist_threshold: threshold on the SQUARED centre distance (m^2); ``4.0`` means 2 m.
        post_max_size: keep at most this many (the best ones); None keeps all.

    Returns:
        (M,) int64 indices into the inputs, best score first, on the inputs' device.
    """
    if centres.ndim != 2 or centres.shape[-1] != 2 or scores.shape != centres.shape[:1]:
        raise ValueError(f"circle_nms: expected centres (N, 2) and scores (N,), got {tuple(centres.shape)} "
                         f"and {tuple(scores.shape)}")
    n = centres.shape[0]
    limit = n if post_max_size is None else min(n, int(post_max_size))
    if n == 0 or limit <= 0:
        return torch.zeros(0, dtype=torch.long, device=centres.device)
    order = torch.sort(scores, descending=True, stable=True).indices  # (N,)
    c = centres[order].float()  # (N, 2) in visiting order
    diff = c[:, None, :] - c[None, :, :]  # (N, 1, 2) - (1, N, 2) -> (N, N, 2)
    sq_dist = diff[..., 0] * diff[..., 0] + diff[..., 1] * diff[..., 1]  # (N, N), same arithmetic as mmdet3d
    # close[i, j]: j is suppressed if i is kept. The relation is symmetric, so a row may also flag
    # earlier items: those are either kept (and then not close to i, else i would be suppressed) or
    # already suppressed, so or-ing a full row into `suppressed` changes nothing about them.
    close = (sq_dist <= sq_dist_threshold).cpu()  # (N, N) bool; one device sync, then a CPU loop
    remaining = torch.ones(n, dtype=torch.bool)
    keep: list[int] = []
    while len(keep) < limit:
        i = int(torch.argmax(remaining.to(torch.uint8)))  # first remaining item in score order
        if not remaining[i]:
            break
        keep.append(i)
        remaining &= ~close[i]
        remaining[i] = False
    return order[torch.tensor(keep, dtype=torch.long, device=order.device)]
