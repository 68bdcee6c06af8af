"""BEV fusion modules (registry ``FUSERS``)."""

from lxl.fusion import concat  # noqa: F401  (registration)
from lxl.fusion.base import FUSERS, Fusion

__all__ = ["FUSERS", "Fusion"]
