"""Reproduction of the paper's tables (``python -m metareg reproduce``): :mod:`metareg.reproduce.runner`."""

from .runner import (
    NOISE_LABEL,
    PAPER,
    REPRO_PRESETS,
    TABLES,
    Reproduction,
    ReproductionPreset,
    kitti_config,
    reproduce,
)

__all__ = [
    "NOISE_LABEL",
    "PAPER",
    "REPRO_PRESETS",
    "TABLES",
    "Reproduction",
    "ReproductionPreset",
    "kitti_config",
    "reproduce",
]
