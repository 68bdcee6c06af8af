"""lxl: an ablation harness for 4D imaging radar + camera 3-D detection around LXL (IEEE T-IV 2023)."""

__version__ = "0.1.0"
