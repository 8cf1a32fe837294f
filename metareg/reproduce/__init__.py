"""Reproduction of the paper's tables: train what a table needs (or reuse it), evaluate, report.

    python -m metareg reproduce table2 --preset quick

Presets of a reproduction:
    quick  embedded synthetic data, the ``cpu`` model preset, a short schedule (Table 2 in about
           15 minutes on two CPU cores). What a laptop can check.
    long   embedded data, the ``cpu`` model with the learning study's recipe (a flow embedding
           over all 64 frame-2 centres, lr x0.7 every sixth of the run): rigid-shape models for
           6000 steps without the paper's cycle-consistency term (its second forward pass buys
           twice the steps; 0.8-1.4 h per model on the AMD EPYC 2-core machine, two side by
           side), three seeds for Table 2; scene-flow models at 2048 points per frame for 4500
           steps without the term, on 1800 training scenes of a 2000-scene embedded set
           (1.7-2.9 h per model there). At most three hours per model.
           ``--ship`` puts its trained models into ``metareg/pretrained/long``, from where they
           are reused unless ``--retrain``.
    paper  the real datasets, the ``paper`` model preset and its full schedule (for a GPU).
    tiny   the ``tiny`` model on a sliver of synthetic data: exercises every code path in
           seconds (tests and CI); its numbers mean nothing.

The trainings a table needs run side by side, in up to ``jobs`` processes (default: one per CPU
core, each with its share of the threads; 1 on a GPU): on two cores, two one-thread trainings
finish well before the same two trained one after the other on two threads.

Runs live in ``runs/<preset>/<dataset>/<model>`` and are reused when their checkpoint has the
same configuration and has finished (or resumed when it has not). Results go to
``results/<preset>/<table>.md`` and ``.json``: our numbers beside the paper's, with the
settings, data and compute used. Nothing here looks at the paper's numbers to choose anything.

Files: ``paper`` (the paper's numbers), ``presets`` (the table of reproduction presets),
``runner`` (:class:`Reproduction`: trainings, their process pool, evaluation, the results it
writes) and ``tables`` (one function per table, and :func:`reproduce`).
"""

from .paper import NOISE_LABEL, PAPER, TABLES
from .presets import REPRO_PRESETS, ReproductionPreset
from .runner import Reproduction
from .tables import kitti_config, reproduce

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
