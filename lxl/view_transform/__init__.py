"""View-transform plugins: image perspective-view features -> the shared BEV grid.

Built-in plugins register on import; third-party ones through the ``lxl.view_transforms`` entry-point group.
"""

from lxl.view_transform import (  # noqa: F401  (registration of the built-in plugins)
    crn_occupancy,
    depth_sampling,
    depth_supervised,
    lss_splat,
    lxl_occupancy,
    sampling,
)
from lxl.view_transform.base import (
    DEPTH,
    IMAGE_FEATS,
    KNOWN_NEEDS,
    RADAR_OCCUPANCY,
    RADAR_POINTS,
    VIEW_TRANSFORMS,
    HeightCompression,
    ViewTransform,
    ViewTransformInput,
    ViewTransformOutput,
    build_view_transform,
)

__all__ = [
    "DEPTH",
    "IMAGE_FEATS",
    "KNOWN_NEEDS",
    "RADAR_OCCUPANCY",
    "RADAR_POINTS",
    "VIEW_TRANSFORMS",
    "HeightCompression",
    "ViewTransform",
    "ViewTransformInput",
    "ViewTransformOutput",
    "build_view_transform",
]
