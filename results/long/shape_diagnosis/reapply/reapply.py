"""Apply a shipped `long` shape model again and again to its own output (issue 13's measurement).

    python results/long/shape_diagnosis/reapply/reapply.py metareg/pretrained/long/synthshapes40/meta_v128.pt

On the first 100 unseen SynthShapes40 test pairs (the paper's protocol: Euler angles each in
[0, 45] degrees), the predicted flow is fitted with Kabsch, the source is moved by the fit and the
model is applied again, four times. Printed: the geodesic error of the accumulated rotation against
the true one after 0-4 applications. A model that learned to close a misalignment keeps it falling;
one that learned what the training motions look like on average does not.
"""

import sys

import numpy as np
import torch

from metareg.core.metrics import fit_rigid
from metareg.data.named import splits
from metareg.engine.checkpoint import load_model
from metareg.refine import rotation_angle_deg

torch.set_num_threads(1)
model = load_model(sys.argv[1])[0].eval()
_, _, test = splits("synthshapes40", "/work/data", num_points=model.config.train.num_points)


def angle(R: torch.Tensor, R_true: torch.Tensor) -> float:
    return rotation_angle_deg((R[0] @ R_true.T).double().numpy())


errors = [[] for _ in range(5)]
with torch.no_grad():
    for i in range(100):
        pair = test[i]
        src, tgt = pair["source"][None].float(), pair["target"][None].float()
        R_true = pair["rotation"].float()
        moved, R_all = src.clone(), torch.eye(3)[None]
        errors[0].append(angle(R_all, R_true))
        for k in range(1, 5):
            R, t = fit_rigid(moved, moved + model(moved, tgt)["flow"])
            moved, R_all = moved @ R.transpose(1, 2) + t[:, None], R @ R_all
            errors[k].append(angle(R_all, R_true))
print(sys.argv[1])
for k, e in enumerate(np.array(errors)):
    print(
        f"after {k} applications: rotation error median {np.median(e):.2f} deg, mean {e.mean():.2f}, "
        f"under 5 deg {np.mean(e < 5):.0%}, under 2 deg {np.mean(e < 2):.0%}"
    )
