"""Measurements beside the `long` reproduction's tables, one subcommand each.

    python benchmarks/long_studies.py seeds --latent 32 --seeds 1 2 --out v32_seeds.json
    python benchmarks/long_studies.py icp --out results/long/icp_table2.md
    python benchmarks/long_studies.py reapply metareg/pretrained/long/synthshapes40/f3d.pt \
        metareg/pretrained/long/synthshapes40/meta_v128.pt --out results/long/reapply.txt
    python benchmarks/long_studies.py longer --model ours --steps 12000 --out ours_s12000.json

- ``seeds``: more seeds of one Table 1 row. Each run is Table 1's configuration of latent size v
  with another seed (run ``meta_v<v>_seed<s>``, the name Table 2 gives its v = 128 seeds),
  trained side by side as ``reproduce`` trains, then evaluated on the test split as Table 1's
  rows are. Writes one row of metrics per seed (merged into ``--out`` when it exists).
- ``icp``: ICP from the identity and the zero flow on Table 2's test pairs, by the same
  evaluation, splits and point count as Table 2's F3D and ours rows.
- ``reapply``: apply a shape model again and again to its own output. On the first ``--pairs``
  test pairs the predicted flow is fitted by Kabsch, the source moved by the fit and the model
  applied again; printed is the geodesic error of the accumulated rotation after each
  application. A model that learned to close a misalignment keeps it falling.
- ``longer``: Table 2's run of F3D or ours for ``--steps`` steps instead of the preset's, with
  the learning-rate schedule stretched by the same factor; evaluated on the test split.

Common options: ``--preset`` (the reproduction preset, ``long``), ``--data-root`` (``data``),
``--runs`` (``runs``: trainings go to ``<runs>/<preset>/<dataset>/<run>``, where ``reproduce``
finds them, and resume from their checkpoint) and ``--threads``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
import torch

from metareg.core.baselines import icp_predictor, zero_flow_predictor
from metareg.core.metrics import fit_rigid
from metareg.engine.checkpoint import load_model
from metareg.engine.evaluate import format_table, model_predictor, write_json
from metareg.engine.provenance import provenance, provenance_line, shown_command
from metareg.refine import rotation_angle_deg
from metareg.reproduce.runner import Reproduction


def _command(a: argparse.Namespace) -> str:
    """This script's command line as given to main() (which a test may call in its own process)."""
    return shown_command([__file__, *a.argv])


def _reproduction(a: argparse.Namespace, jobs: int = 1) -> Reproduction:
    return Reproduction(a.preset, data_root=a.data_root, runs=a.runs, jobs=jobs, progress=False)


def seeds(a: argparse.Namespace) -> dict:
    """Train and evaluate Table 1's configuration of latent size v with each of ``a.seeds``."""
    if any(s < 0 for s in a.seeds):
        raise ValueError(f"--seeds must be non-negative integers, got {a.seeds}.")
    r = _reproduction(a, jobs=len(a.seeds))
    ds = r.p.shapes
    specs = [
        (f"meta_v{a.latent}_seed{s}", ds, r.config(meta=True, latent_dim=a.latent, seed=s)) for s in a.seeds
    ]
    out = Path(a.out) if a.out else None
    rows = json.loads(out.read_text()) if out is not None and out.exists() else {}
    rows.pop("provenance", None)  # the file's record of an earlier run: this run writes its own
    for s, (_, _, cfg), model in zip(a.seeds, specs, r.models(specs)):
        rows[f"seed {s}"] = r.evaluate(model_predictor(model), ds, cfg)
        print(f"v = {a.latent} seed {s}: EPE {rows[f'seed {s}']['epe']:.4f}", flush=True)
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        record = {**rows, "provenance": provenance(r.config(meta=True, latent_dim=a.latent), _command(a))}
        out.write_text(json.dumps(record, indent=2, sort_keys=True) + "\n")
    return rows


def icp(a: argparse.Namespace) -> dict:
    """ICP and the zero flow on Table 2's test pairs, as Table 2 evaluates F3D and ours."""
    r = _reproduction(a)
    config = r.config(meta=False, task="shapes")
    rows = {
        name: r.evaluate(predictor, r.p.shapes, config)
        for name, predictor in (("ICP", icp_predictor()), ("zero flow", zero_flow_predictor()))
    }
    table = format_table(rows, {})
    print(table)
    if a.out:
        line = provenance_line(provenance(command=_command(a)))
        text = f"# ICP and the zero flow on Table 2's test pairs\n\n{line}\n\n{table}\n"
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        Path(a.out).write_text(text)
    return rows


def reapply(a: argparse.Namespace) -> dict[str, list[np.ndarray]]:
    """Rotation errors (degrees) after 0 .. ``a.applications`` applications, per checkpoint."""
    if a.pairs < 1 or a.applications < 1:
        raise ValueError(
            f"--pairs and --applications must be at least 1, got {a.pairs} and {a.applications}."
        )
    r = _reproduction(a)
    lines, found = [provenance_line(provenance(command=_command(a)))], {}
    for path in a.checkpoints:
        if not Path(path).is_file():
            raise ValueError(f"Checkpoint {path} does not exist; expected a .pt file of a shape model.")
        model = load_model(path)[0]
        _, _, test = r.data(r.p.shapes, model.config, test_only=True)
        n = min(a.pairs, len(test))
        errors = np.zeros((a.applications + 1, n))
        with torch.no_grad():
            for i in range(n):
                pair = test[i]
                src, tgt = pair["source"][None].float(), pair["target"][None].float()
                R_true = pair["rotation"].double()
                moved, R_all = src.clone(), torch.eye(3)[None]
                for k in range(a.applications + 1):
                    if k > 0:
                        # the fit of this application, composed with the motions before it
                        R, t = fit_rigid(moved, moved + model(moved, tgt)["flow"])
                        moved, R_all = moved @ R.transpose(1, 2) + t[:, None], R @ R_all
                    errors[k, i] = rotation_angle_deg((R_all[0].double() @ R_true.T).numpy())
        found[path] = errors
        lines.append(f"{path} ({n} test pairs)")
        for k, e in enumerate(errors):
            lines.append(
                f"after {k} applications: rotation error median {np.median(e):.2f} deg, mean {e.mean():.2f}, "
                f"under 5 deg {np.mean(e < 5):.0%}, under 2 deg {np.mean(e < 2):.0%}"
            )
    print("\n".join(lines))
    if a.out:
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        Path(a.out).write_text("\n".join(lines) + "\n")
    return found


def longer(a: argparse.Namespace) -> dict:
    """Train Table 2's F3D or ours (seed ``a.seed``) for ``a.steps`` steps and evaluate it."""
    if a.steps < 1:
        raise ValueError(f"--steps must be at least 1, got {a.steps}.")
    r = _reproduction(a)
    c = r.config(meta=a.model == "ours", seed=a.seed)
    # the preset's schedule stretched to the new length: the same number of decays
    decay_steps = max(1, c.train.lr_decay_steps * a.steps // c.train.steps)
    c = dataclasses.replace(
        c, train=dataclasses.replace(c.train, steps=a.steps, lr_decay_steps=decay_steps)
    ).validate()
    name = ("f3d" if a.model == "f3d" else f"meta_v{c.meta.latent_dim}") + f"_s{a.steps}"
    name += f"_seed{a.seed}" if a.seed else ""
    model = r.model(name, r.p.shapes, c)
    row = r.evaluate(model_predictor(model), r.p.shapes, c)
    print(format_table({name: row}, {}))
    if a.out:
        write_json(
            a.out,
            {
                "run": name,
                "steps": a.steps,
                "lr_decay_steps": decay_steps,
                "test": row,
                "provenance": provenance(c, _command(a)),
            },
        )
    return row


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--preset", default="long", help="reproduction preset (default: long)")
    common.add_argument("--data-root", default="data", help="folder of the datasets (default: data)")
    common.add_argument("--runs", default="runs", help="folder of the training runs (default: runs)")
    common.add_argument("--threads", type=int, default=None, help="intra-op threads (default: torch's)")
    common.add_argument("--out", default=None, help="file to write the result to (default: print only)")
    sub = p.add_subparsers(dest="study", required=True)
    s = sub.add_parser("seeds", parents=[common], help="more seeds of one Table 1 row")
    s.add_argument("--latent", type=int, required=True, help="latent size v")
    s.add_argument("--seeds", type=int, nargs="+", required=True, help="seeds to train (in parallel)")
    sub.add_parser("icp", parents=[common], help="ICP and the zero flow on Table 2's test pairs")
    s = sub.add_parser("reapply", parents=[common], help="apply a shape model repeatedly to its own output")
    s.add_argument("checkpoints", nargs="+", help="shape-model checkpoints (.pt)")
    s.add_argument("--pairs", type=int, default=100, help="test pairs (default: 100)")
    s.add_argument("--applications", type=int, default=4, help="applications of the model (default: 4)")
    s = sub.add_parser("longer", parents=[common], help="Table 2's run for more steps")
    s.add_argument("--model", choices=("f3d", "ours"), required=True)
    s.add_argument("--steps", type=int, required=True, help="training steps")
    s.add_argument("--seed", type=int, default=0)
    return p


def main(argv: list[str] | None = None):
    argv = sys.argv[1:] if argv is None else list(argv)
    a = parser().parse_args(argv)
    a.argv = argv
    if a.threads is not None:
        if a.threads < 1:
            raise SystemExit(f"--threads must be at least 1, got {a.threads}.")
        torch.set_num_threads(a.threads)
    return {"seeds": seeds, "icp": icp, "reapply": reapply, "longer": longer}[a.study](a)


if __name__ == "__main__":
    main()
