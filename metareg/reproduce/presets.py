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
    seeds: int = 1  # Table 2 trains every model with seeds 0 .. seeds - 1; the other tables use seed 0
    # Configuration overrides (YAML-style, as in a --config file) of the rigid-shape models and of the
    # scene-flow models, on top of the model preset.
    shape_config: dict | None = None
    scene_config: dict | None = None
    lr_decay: float = 0.7
    # Steps of the scene-flow models and their learning-rate decay interval when they differ from
    # ``steps`` and ``lr_decay_steps`` (None: the same).
    scene_steps: int | None = None
    scene_lr_decay_steps: int | None = None
    # Folder under metareg/pretrained whose weights are reused (unless --retrain) for runs that are
    # not in the runs folder; `reproduce --ship` writes them there.
    shipped: str | None = None
    # KITTI-style sets Table 5 also evaluates, each in rows of its own beside the paper's (the
    # two-sweep KITTI-like scans, harder than the paper's data: metareg.data.kittilike)
    lidar_extra: tuple[str, ...] = ()


#: The `long` preset's rigid-shape models: the cpu preset with a flow embedding that sees every one of
#: the 64 set-conv-2 centres of frame 2 (the cpu preset's 16 nearest miss most of a large motion), and
#: without the paper's cycle-consistency term (lambda 0 instead of 0.3; a stated deviation from the
#: paper's loss). The term's second forward pass costs half of every step, and in the learning study it
#: gave nothing measurable in validation EPE at 2000 steps (1.390 with it, 1.407 without); the seconds
#: it frees buy twice the steps (LONG_SHAPE_STEPS) in the same hours. On the held-out training shapes
#: the three seeds' validation EPE at the end went from 1.06-1.09 (F3D) and 0.92-1.10 (ours) after 3000
#: steps with the term to 0.91-1.00 and 0.76-0.84 after 6000 without it (results/long/README.md).
#: Two of the paper's readings, adopted after the recipe study (results/study/README.md) measured
#: each against the recipe before it: theta_2 reaches every layer (the default meta.meta_layers,
#: not sa, fe and su only), and the KL term is weighted by the paper's lambda, 0.3 (not 1e-3).
LONG_SHAPES = {"learner": {"fe_nsample": 64}, "loss": {"cycle_weight": 0.0, "kl_weight": 0.3}}
#: Their steps, lr x0.7 every sixth of them: 6000 took 0.78-1.20 h (F3D) and 0.91-1.36 h (ours), two
#: side by side at one thread each on the AMD EPYC 2-core machine (2026-12-18).
LONG_SHAPE_STEPS = 6000

#: The `long` preset's scene-flow models see FlyingShapes3D at the paper's 2048 points per frame: at 512
#: the point spacing (0.47 m) equals the median flow (0.45 m), so the flow is below what a frame-2 sampling
#: resolves (results/study/README.md). Set-conv centres x2. Radii 1.5 / 3 / 6 / 12 m, three times the
#: paper's: with the paper's 0.5 / 1 / 2 / 4 the median ball of set conv 1-4 holds 2 / 2 / 1 / 1 of these
#: sparse scenes' points (those radii were chosen for FlyingThings3D), with these 16 / 15 / 11 / 8
#: (`benchmarks/scene_diagnosis.py occupancy`). The flow embedding over 64 frame-2 centres, as for the
#: shapes. The paper's configuration stayed at the zero flow for 770 steps; this one was the only variant
#: tried to leave it (validation EPE 0.565 at step 900 against the zero flow's 0.609;
#: results/long/README.md).
LONG_SCENES = {
    "learner": {"npoint": [512, 128, 32, 8], "radius": [1.5, 3.0, 6.0, 12.0], "fe_nsample": 64},
    # Ours: the paper's batch norms with theta_2 held small (loss.theta_weight, not in the paper).
    # Unpenalised, one pair per batch took over the batch norms (the zero flow); with
    # meta.pair_scale against that, theta_2 grew to 16.6 x theta_1 and ours stayed at the zero
    # flow for 2000 steps; with theta_weight 1 (theta_2 at 0.1-0.5 % of theta_1) it left the zero
    # flow between steps 1500 and 2000, as F3D did with seed 1 (results/long/README.md). The penalty
    # applies to ours only: F3D, EM and LM have no theta_2 (Reproduction.config).
    # Without the cycle-consistency term (lambda 0, as for the shapes): on 1800 training scenes the
    # runs with it stayed at the zero flow until they were stopped (1490-2100 steps), those without
    # left it by the first validation, at step 375.
    "loss": {"theta_weight": 1.0, "cycle_weight": 0.0},
    "train": {"num_points": 2048},
    # theta_2 in the set convs, the flow embedding and the set up-convs only, not the paper's every
    # layer: the shipped scene models were trained so, and the scene study has yet to measure the
    # paper's reading on scenes with the remedies for the penalty above.
    "meta": {"meta_layers": ["sa*", "fe.*", "su*"]},
}
#: Their steps, lr x0.7 every sixth of them, on 1800 training scenes (the 2000-scene set, every 10th
#: held out; the embedded 180 over-fitted by 3000 steps): 4500 took 2.14-2.18 h (F3D), 2.41-2.55 h
#: (ours), 1.69 h (LM) and 2.52 h (EM), two side by side at one thread each on the AMD EPYC 2-core
#: machine (2026-12-18/19). Test EPE of the shipped models F3D 0.2494, ours 0.2459, EM 0.2028, LM
#: 0.4236 against ICP's 0.3153 and the zero flow's 0.5780 (results/long/README.md). A run resumes
#: from its checkpoint in the runs folder (`--runs`).
LONG_SCENE_STEPS = 4500

REPRO_PRESETS = {
    "quick": ReproductionPreset(
        "cpu",
        600,
        200,
        "synthshapes40",
        "flyingshapes3d",
        "kittilike",
        8192,
        lidar_extra=("kittilike_sweeps",),
    ),
    # What two CPU cores train in at most three hours per model, two models side by side (one
    # thread each; LONG_SHAPE_STEPS and LONG_SCENE_STEPS give the wall times). The learning study
    # (results/study/README.md) chose the flow embedding over all 64 centres of frame 2 (EPE -21 %
    # at 2000 steps), the decay of the learning rate (-17 %) and, for the shapes, dropping the
    # cycle term for twice the steps.
    "long": ReproductionPreset(
        "cpu",
        LONG_SHAPE_STEPS,
        LONG_SHAPE_STEPS // 6,
        "synthshapes40",
        "flyingshapes3d",
        "kittilike",
        8192,
        # 2000 training scenes (1800 after the held-out tenth) instead of the embedded 200
        sizes={"flyingshapes3d": (2000, 50)},
        seeds=3,
        shape_config=LONG_SHAPES,
        scene_config=LONG_SCENES,
        scene_steps=LONG_SCENE_STEPS,
        scene_lr_decay_steps=LONG_SCENE_STEPS // 6,
        shipped="long",
        lidar_extra=("kittilike_sweeps",),
    ),
    "paper": ReproductionPreset(
        "paper",
        100_000,
        20_000,
        "modelnet40",
        "flyingthings3d",
        "kitti",
        16384,
        nsfp_iterations=1000,
        # the paper's lambda in front of the KL term too (for F3D it does not act)
        shape_config={"loss": {"kl_weight": 0.3}},
        scene_config={"loss": {"kl_weight": 0.3}},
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
        sizes={
            "synthshapes40": (2, 1),
            "flyingshapes3d": (10, 3),
            "kittilike": (0, 2),
            "kittilike_sweeps": (0, 2),
        },
        eval_limit=8,
        nsfp_iterations=5,
        lidar_extra=("kittilike_sweeps",),
    ),
}
