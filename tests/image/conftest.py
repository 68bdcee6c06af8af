"""The paper's image branch values for the image tests, from the composed config (conf/image/yolox_s.yaml)."""

import copy

import pytest
from omegaconf import OmegaConf

from lxl.api import compose
from lxl.image import YOLOXPAFPN, CSPDarknet

#: ``cfg.image`` of the ``lxl_vod`` experiment: YOLOX-S, the 384-channel projection, no checkpoint.
PAPER_IMAGE = OmegaConf.to_container(compose(["experiment=lxl_vod"]).image, resolve=True)


@pytest.fixture
def paper_image() -> dict:
    """A fresh copy of :data:`PAPER_IMAGE` (tests may change it): ``ImageEncoder(**paper_image)`` is LXL's."""
    return copy.deepcopy(PAPER_IMAGE)


@pytest.fixture
def yolox_s():
    """``yolox_s(**backbone_kwargs) -> (CSPDarknet, YOLOXPAFPN)``: the paper's YOLOX-S backbone (``backbone_kwargs``
    replaced) and a neck with the paper's width on it."""

    def make(**backbone_kwargs) -> tuple[CSPDarknet, YOLOXPAFPN]:
        p = PAPER_IMAGE
        backbone = CSPDarknet(**{"deepen_factor": p["deepen_factor"], "widen_factor": p["widen_factor"],
                                 **backbone_kwargs})
        return backbone, YOLOXPAFPN(backbone.out_channels, p["neck_channels"], num_csp_blocks=p["num_csp_blocks"])

    return make
