"""ICP and the zero flow on Table 2's 500 test pairs (the unseen categories 20-39), beside the
learned models' rows: what a user would pick instead, on the same pairs.

    python results/long/shape_diagnosis/icp_table2.py [--data-root /work/data]

Point-to-point ICP from the identity (`metareg.core.baselines.icp`, 50 iterations, tolerance
1e-5, the settings of Tables 4 and 5), evaluated by the same `Reproduction.evaluate`, splits and
point count as `reproduce table2 --preset long` uses for F3D and ours. Prints one row per
method in the tables' format.
"""

import argparse

import torch

from metareg.core.baselines import icp_predictor, zero_flow_predictor
from metareg.engine.evaluate import format_table
from metareg.reproduce.runner import Reproduction

p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
p.add_argument("--data-root", default="/work/data")
a = p.parse_args()
torch.set_num_threads(1)
r = Reproduction("long", data_root=a.data_root)
config = r.config(meta=False, task="shapes")
rows = {
    name: r.evaluate(predictor, "synthshapes40", config)
    for name, predictor in (("ICP", icp_predictor()), ("zero flow", zero_flow_predictor()))
}
print(format_table(rows, {}))
