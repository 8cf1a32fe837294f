"""Train a subset of Table 1's `long` runs (by latent size v) exactly as `reproduce table1` would.

python results/long/shape_diagnosis/table1/table1_part.py 32 64   (two processes, one thread each;
one v: one process at two threads). Runs go to /work/runs/long/synthshapes40/meta_v<v>, where
`python -m metareg reproduce table1 --preset long --runs /work/runs --data-root /work/data`
reuses them.
"""

import sys

import torch

from metareg.reproduce.runner import Reproduction
from metareg.reproduce.tables import table1_specs

if __name__ == "__main__":
    torch.set_num_threads(2)
    r = Reproduction("long", data_root="/work/data", runs="/work/runs", jobs=2)
    r.models(table1_specs(r, [int(v) for v in sys.argv[1:]]))
    print(r.trained, flush=True)
