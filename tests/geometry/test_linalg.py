import numpy as np
import pytest
import torch

from lxl.data.synthetic import VOD_CAM_T_RADAR, VOD_P2
from lxl.geometry.linalg import inverse_4x4


def test_inverse_4x4_matches_the_lu_inverse_on_random_and_projection_matrices():
    g = torch.Generator().manual_seed(0)
    m = torch.randn(64, 4, 4, generator=g, dtype=torch.float64) + 4 * torch.eye(4, dtype=torch.float64)
    torch.testing.assert_close(inverse_4x4(m), torch.linalg.inv(m), rtol=1e-12, atol=1e-12)
    # a real projection radar -> [u d, v d, d, 1]: entries from 1e-2 to 1.5e3
    p = np.eye(4)
    p[:3] = VOD_P2 @ VOD_CAM_T_RADAR
    t = torch.from_numpy(p)
    inv = inverse_4x4(t)
    torch.testing.assert_close(inv, torch.linalg.inv(t), rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(inv @ t, torch.eye(4, dtype=torch.float64), rtol=0, atol=1e-12)


def test_inverse_4x4_keeps_batch_dims_and_refuses_other_shapes():
    m = torch.eye(4).expand(2, 3, 4, 4) * 2
    assert inverse_4x4(m).shape == (2, 3, 4, 4) and torch.allclose(inverse_4x4(m), m / 4)
    with pytest.raises(ValueError, match=r"expected \(\.\.\., 4, 4\), got \(3, 3\)"):
        inverse_4x4(torch.eye(3))
