"""Training EPE of the lr 3e-3 probe runs against the shipped lr 1e-3 runs, 100-step means over the
steps both logged (the same seed, hence the same batches at the same steps).

    python results/long/scene_diagnosis/lr/compare.py   # reads /work/runs/long/lr/*/train.csv
"""

import csv


def rows(p):
    return {int(r["step"]): float(r["epe"]) for r in csv.DictReader(open(p))}


for name, a, b in [
    (
        "F3D",
        "/work/runs/long/lr/f3d_lr3e-3/train.csv",
        "/work/main/metareg/pretrained/long/flyingshapes3d/f3d.train.csv",
    ),
    (
        "ours",
        "/work/runs/long/lr/meta_v128_lr3e-3/train.csv",
        "/work/main/metareg/pretrained/long/flyingshapes3d/meta_v128.train.csv",
    ),
]:
    x, y = rows(a), rows(b)
    last = max(x)
    out = []
    for lo in range(0, last, 100):
        ks = [k for k in x if lo < k <= lo + 100 and k in y]
        if len(ks) < 10:
            continue
        mx, my = sum(x[k] for k in ks) / len(ks), sum(y[k] for k in ks) / len(ks)
        out.append(f"{lo + 1}-{lo + 100}: {mx:.3f} vs {my:.3f}")
    print(name, "training EPE, lr 3e-3 vs 1e-3 (same batches), 100-step means:", "; ".join(out))
