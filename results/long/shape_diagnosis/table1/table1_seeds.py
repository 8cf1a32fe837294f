"""More seeds of one Table 1 row: is v = 128's minimum beyond the seed-to-seed spread?

python results/long/shape_diagnosis/table1/table1_seeds.py 32 1 2   (latent size v, then seeds;
two seeds: two processes, one thread each). Each run is Table 1's `long` configuration of that v
with the given seed, trained into /work/runs/long/synthshapes40/meta_v<v>_seed<s> (the name Table
2 gives its v = 128 seeds), then evaluated on the unseen-category test pairs like Table 1's rows.
Writes seeds_v<v>.json beside this script: each seed's metrics.
"""

import json
import sys
from pathlib import Path

import torch

from metareg.engine.evaluate import model_predictor
from metareg.reproduce.runner import Reproduction

if __name__ == "__main__":
    torch.set_num_threads(2)
    v, seeds = int(sys.argv[1]), [int(s) for s in sys.argv[2:]]
    r = Reproduction("long", data_root="/work/data", runs="/work/runs", jobs=2)
    ds = r.p.shapes
    specs = [(f"meta_v{v}_seed{s}", ds, r.config(meta=True, latent_dim=v, seed=s)) for s in seeds]
    models = r.models(specs)
    print(r.trained, flush=True)
    out = Path(__file__).with_name(f"seeds_v{v}.json")
    rows = json.loads(out.read_text()) if out.exists() else {}
    for s, (_, _, cfg), model in zip(seeds, specs, models):
        rows[f"seed {s}"] = r.evaluate(model_predictor(model), ds, cfg)
        print(f"v = {v} seed {s}: EPE {rows[f'seed {s}']['epe']:.4f}", flush=True)
    out.write_text(json.dumps(rows, indent=2, sort_keys=True) + "\n")
