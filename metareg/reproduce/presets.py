"""Reproduction presets: for each, the model preset, the schedule, the datasets and the sizes.

One :class:`ReproductionPreset` per entry of :data:`REPRO_PRESETS` (each described in the docstring of
:mod:`metareg.reproduce`); ``--preset NAME`` picks one.
"""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class ReproductionPreset:
    model: str  # model preset
    steps: int
    lr_decay_steps: int
    shapes: str  # ModelNet-style dataset
    scenes: str  # FlyingThings3D-style dataset
    lidar: str  # KITTI-style dataset
    kitti_points: int
    sizes: dict | None = None  # embedded dataset sizes (None: defaults)
    eval_limit: int | None = None  # pairs per evaluation (None: the whole test split)
    nsfp_iterations: int = 300
    batch_size: int | None = None


REPRO_PRESETS = {
    "quick": ReproductionPreset("cpu", 600, 200, "synthshapes40", "flyingshapes3d", "kittilike", 8192),
    "paper": ReproductionPreset(
        "paper", 100_000, 20_000, "modelnet40", "flyingthings3d", "kitti", 16384, nsfp_iterations=1000
    ),
    "tiny": ReproductionPreset(
        "tiny",
        6,
        3,
        "synthshapes40",
        "flyingshapes3d",
        "kittilike",
        512,
        # at least 10 training scenes: every 10th is held out for validation
        sizes={"synthshapes40": (2, 1), "flyingshapes3d": (10, 3), "kittilike": (0, 2)},
        eval_limit=8,
        nsfp_iterations=5,
    ),
}
