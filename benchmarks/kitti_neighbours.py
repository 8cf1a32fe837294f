"""Table 5's scene models on the KITTI-style scans: which neighbourhoods at which point count.

The long preset's scene models were trained at 2048 points per frame. Table 5 evaluates them at
8192 with the set-conv centre counts scaled by the point count (``kitti_config``); the flow
embedding then still takes the 64 nearest frame-2 centres, among four times as many, so it
looks about half as far (the scans are surfaces: the k nearest of 4x as many cover about a
quarter of the area). This driver measures, for each checkpoint and the zero flow:

- ``8192``: Table 5's setting (centres x4, flow-embedding k 64);
- ``8192, k x4``: the same with the flow embedding's k scaled with the density (64 -> 256), so
  that it covers the area it covered in training;
- ``2048``: the point count the models were trained at (nothing scaled).

    python benchmarks/kitti_neighbours.py --data-root data --out kitti_neighbours.json \\
        metareg/pretrained/long/flyingshapes3d/f3d.pt metareg/pretrained/long/flyingshapes3d/meta_v128.pt
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

from metareg.cli import model_name
from metareg.core.baselines import zero_flow_predictor
from metareg.core.meta import MetaRegistration
from metareg.data.named import splits
from metareg.engine.checkpoint import load_model
from metareg.engine.evaluate import evaluate, format_table, model_predictor
from metareg.engine.provenance import provenance
from metareg.reproduce import kitti_config


def settings(config, points: int):
    """name -> configuration of the model at the KITTI-style scans' point count ``points``."""
    scaled = kitti_config(config, points)
    factor = points / config.train.num_points
    k = int(round(config.learner.fe_nsample * factor))
    wide = dataclasses.replace(scaled, learner=dataclasses.replace(scaled.learner, fe_nsample=k))
    return {
        f"{points}": scaled,
        f"{points}, flow-embedding k {k}": wide,
        f"{config.train.num_points}": config,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoints", nargs="+", help="scene-flow models trained on FlyingShapes3D")
    p.add_argument("--data-root", default="data")
    p.add_argument("--dataset", default="kittilike")
    p.add_argument("--points", type=int, default=8192, help="Table 5's point count (default: 8192)")
    p.add_argument("--limit", type=int, help="scans to evaluate (default: all)")
    p.add_argument(
        "--settings",
        action="append",
        choices=["table5", "scaled", "trained"],
        help="one of the three settings to measure, repeated for more (default: all); one value per "
        "flag, so that the checkpoints after it stay checkpoints",
    )
    p.add_argument("--out", type=Path)
    a = p.parse_args()
    a.settings = a.settings or ["table5", "scaled", "trained"]
    rows, zero = {}, {}
    for path in a.checkpoints:
        model, _ = load_model(path)
        chosen = dict(zip(["table5", "scaled", "trained"], settings(model.config, a.points).items()))
        for setting, cfg in (chosen[name] for name in a.settings):
            n = cfg.train.num_points
            _, _, test = splits(a.dataset, a.data_root, num_points=n)
            if n not in zero:
                zero[n] = evaluate(
                    zero_flow_predictor(), test, cfg, batch_size=1, num_points=n, limit=a.limit
                )
                rows[f"zero flow, {n} points"] = zero[n]
            scaled = MetaRegistration(cfg)
            scaled.load_state_dict(model.state_dict())  # the geometry changes, the weights do not
            name = f"{model_name(model.config)}, {setting}"
            rows[name] = evaluate(
                model_predictor(scaled), test, cfg, batch_size=1, num_points=n, limit=a.limit
            )
            print(f"{name}: EPE {rows[name]['epe']:.4f}", flush=True)
    print(format_table(rows))
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(
            json.dumps(
                {
                    "dataset": a.dataset,
                    "checkpoints": a.checkpoints,
                    "rows": rows,
                    "provenance": provenance(),
                },
                indent=2,
            )
        )


if __name__ == "__main__":
    main()
