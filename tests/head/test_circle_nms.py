"""Circle NMS: vectorised implementation vs the literal greedy loop, and squared-distance semantics."""

import pytest
import torch

from lxl.head import circle_nms


def naive_circle_nms(centres, scores, thresh, post_max_size=83):
    """The literal mmdet3d loop: sort by score, suppress j if (xi - xj)^2 + (yi - yj)^2 <= thresh."""
    order = torch.sort(scores, descending=True, stable=True).indices.tolist()
    x, y = centres[:, 0], centres[:, 1]  # float32 scalars, like mmdet3d's float32 numpy arrays
    suppressed = [False] * len(order)
    keep = []
    for a, i in enumerate(order):
        if suppressed[i]:
            continue
        keep.append(i)
        for j in order[a + 1:]:
            if not suppressed[j] and (x[i] - x[j]) ** 2 + (y[i] - y[j]) ** 2 <= thresh:
                suppressed[j] = True
    return keep[:post_max_size]


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("thresh", [0.3, 0.85, 4.0, 12.0])
def test_matches_naive_loop_on_random_boxes(seed, thresh):
    g = torch.Generator().manual_seed(seed)
    n = int(torch.randint(1, 300, (1,), generator=g))
    centres = torch.rand(n, 2, generator=g) * torch.tensor([20.0, 10.0])  # dense enough for heavy suppression
    scores = torch.rand(n, generator=g)
    post = [83, 5, None][seed % 3]
    keep = circle_nms(centres, scores, thresh, post_max_size=post)
    expected = naive_circle_nms(centres, scores, thresh, post_max_size=n if post is None else post)
    assert keep.tolist() == expected
    assert keep.dtype == torch.long


def test_threshold_is_on_squared_distance():
    centres = torch.tensor([[0.0, 0.0], [1.9, 0.0], [10.0, 0.0], [12.1, 0.0]])
    scores = torch.tensor([0.9, 0.8, 0.7, 0.6])
    # 1.9 m apart: 3.61 <= 4 -> suppressed; 2.1 m apart: 4.41 > 4 -> kept
    assert circle_nms(centres, scores, 4.0).tolist() == [0, 2, 3]
    # a 4 m *radius* would suppress both pairs; the squared semantics keeps 2 m as the effective radius
    assert circle_nms(centres, scores, 16.0).tolist() == [0, 2]
    # the bound is inclusive: exactly 2 m apart (4.0 <= 4.0) is suppressed
    assert circle_nms(torch.tensor([[0.0, 0.0], [0.0, 2.0]]), torch.tensor([0.5, 0.6]), 4.0).tolist() == [1]


def test_keeps_best_first_and_caps():
    centres = torch.tensor([[0.0, 0.0], [5.0, 0.0], [10.0, 0.0], [15.0, 0.0]])
    scores = torch.tensor([0.1, 0.4, 0.3, 0.2])
    assert circle_nms(centres, scores, 1.0).tolist() == [1, 2, 3, 0]
    assert circle_nms(centres, scores, 1.0, post_max_size=2).tolist() == [1, 2]


def test_empty_and_bad_input():
    assert circle_nms(torch.zeros(0, 2), torch.zeros(0), 4.0).shape == (0,)
    with pytest.raises(ValueError, match="centres"):
        circle_nms(torch.zeros(3, 3), torch.zeros(3), 4.0)
