"""metareg.data: datasets, synthetic generators, downloads and pictures.

Clouds are (N, 3) float32 tensors; a batch is (B, N, 3). Every pair item is a dict:
source (N, 3), target (M, 3), flow (N, 3) float32, mask (N,) bool, and where they exist
source_color (N, 3) / target_color (M, 3), rotation (3, 3), translation (3,) float32, label () int64.

The named sets the commands take (``splits("synthshapes40")``, ``ensure_embedded``) are in
:mod:`metareg.data.named`.
"""

from .modelnet import (
    SEEN_LABELS,
    UNSEEN_LABELS,
    ModelNet40H5,
    ModelNet40Off,
    RigidPairs,
    euler_to_matrix,
    modelnet40_pairs,
    read_off,
    sample_mesh,
)
from .noise import NOISE_KINDS, apply_noise, data_incompleteness, outliers, position_drift
from .sceneflow import FlyingThings3DNpz, HPLFlowNetFolders, KITTISceneFlowNpz
from .synthshapes import MODELNET40_CATEGORIES, generate_synthshapes40, make_mesh, synth_shape

__all__ = [
    "MODELNET40_CATEGORIES",
    "NOISE_KINDS",
    "SEEN_LABELS",
    "UNSEEN_LABELS",
    "FlyingThings3DNpz",
    "HPLFlowNetFolders",
    "KITTISceneFlowNpz",
    "ModelNet40H5",
    "ModelNet40Off",
    "RigidPairs",
    "apply_noise",
    "data_incompleteness",
    "euler_to_matrix",
    "generate_flyingshapes3d",
    "generate_kittilike",
    "generate_synthshapes40",
    "make_mesh",
    "modelnet40_pairs",
    "outliers",
    "position_drift",
    "read_off",
    "render_category_grid",
    "render_scene_flow",
    "sample_mesh",
    "synth_shape",
]


def __getattr__(name):
    # generators that ray-cast and the matplotlib pictures are imported on first use (keeps import light)
    if name == "generate_flyingshapes3d":
        from .flyingshapes import generate_flyingshapes3d

        return generate_flyingshapes3d
    if name == "generate_kittilike":
        from .kittilike import generate_kittilike

        return generate_kittilike
    if name in ("render_category_grid", "render_scene_flow"):
        from . import pictures

        return getattr(pictures, name)
    raise AttributeError(f"module 'metareg.data' has no attribute {name!r}")
