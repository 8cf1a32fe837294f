"""Generate the embedded synthetic datasets (no download needed).

    python data_scripts/generate_synthetic.py [--root data]
        [--only synthshapes40,flyingshapes3d,kittilike,kittilike_sweeps]
        [--shapes-train 100 --shapes-test 25] [--scenes-train 200 --scenes-test 50]
        [--lidar-train 0 --lidar-test 50] [--seed 0] [--workers N] [--pictures]

Writes data/synthshapes40 (modelnet40_ply_hdf5_2048 layout), data/flyingshapes3d (FlowNet3D npz,
TRAIN_* / TEST_*), data/kittilike_flow/test (kitti_rm_ground npz: the kittilike set, frame 2 = frame
1's points moved by the flow) and data/kittilike_sweeps/test (the same scenes, frame 2 a second lidar
sweep) at the default sizes, which are the ones the commands generate on first use; a set of other
sizes goes to a folder of its own, data/<folder>_<train>x<test> (metareg.data.named.embedded_folder),
where a preset asking for those sizes finds it. A --seed other than 0 adds _seed<N> to the folder's
name, so that such a set never replaces one the commands read (they generate and read seed 0's sets
only). --pictures also renders a category grid and one scene-flow picture per scene set next to the
data.

Each set is written to <folder>.partial first and replaces <folder> only once it is complete
(metareg.data.named.generate_embedded, which training runs use too).
"""

import argparse
import os
import sys
import time

import numpy as np

from metareg.data.named import EMBEDDED_SIZES, embedded_folder, generate_embedded

ALL = ("synthshapes40", "flyingshapes3d", "kittilike", "kittilike_sweeps")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--root", default="data")
    p.add_argument("--only", default=",".join(ALL), help="comma-separated subset of " + ", ".join(ALL))
    # the defaults are the sizes the commands generate on first use (KITTI-like is test-only there)
    shapes, scenes, lidar = (EMBEDDED_SIZES[n] for n in ALL[:3])
    p.add_argument("--shapes-train", type=int, default=shapes[0], help="train shapes per category")
    p.add_argument("--shapes-test", type=int, default=shapes[1], help="test shapes per category")
    p.add_argument("--scenes-train", type=int, default=scenes[0])
    p.add_argument("--scenes-test", type=int, default=scenes[1])
    p.add_argument("--lidar-train", type=int, default=lidar[0], help="KITTI-like train scenes (both sets)")
    p.add_argument("--lidar-test", type=int, default=lidar[1], help="KITTI-like test scenes (both sets)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    p.add_argument("--pictures", action="store_true")
    a = p.parse_args(argv)
    which = [w.strip() for w in a.only.split(",") if w.strip()]
    unknown = set(which) - set(ALL)
    if unknown:
        p.error(f"unknown dataset(s) {sorted(unknown)}; choose from {', '.join(ALL)}")
    for name in which:
        sizes = {
            "synthshapes40": (a.shapes_train, a.shapes_test),
            "flyingshapes3d": (a.scenes_train, a.scenes_test),
            "kittilike": (a.lidar_train, a.lidar_test),
            "kittilike_sweeps": (a.lidar_train, a.lidar_test),
        }[name]
        out = str(embedded_folder(name, a.root, sizes, seed=a.seed))
        t0 = time.time()
        generate_embedded(name, out, *sizes, seed=a.seed, workers=a.workers)
        use = {
            "synthshapes40": f"ModelNet40H5('{out}', 'train') / modelnet40_pairs('{out}', setting='unseen')",
            "flyingshapes3d": f"FlyingThings3DNpz('{out}', 'train')",
            "kittilike": f"KITTISceneFlowNpz('{os.path.join(out, 'test')}')",
            "kittilike_sweeps": f"KITTISceneFlowNpz('{os.path.join(out, 'test')}')",
        }[name]
        print(f"{name}: wrote {out} in {time.time() - t0:.1f} s; load with metareg.data.{use}")
        if a.pictures:
            from metareg.data.pictures import render_category_grid, render_scene_flow

            if name == "synthshapes40":
                print(
                    "  picture:",
                    render_category_grid(out, os.path.join(out, "categories.png"), per_category=4),
                )
            else:
                f = sorted(os.path.join(d, x) for d, _, fs in os.walk(out) for x in fs if x.endswith(".npz"))[
                    0
                ]
                z = np.load(f)
                p1, p2, fl = (
                    (z["points1"], z["points2"], z["flow"])
                    if "points1" in z
                    else (z["pos1"], z["pos2"], z["gt"])
                )
                up = "-y" if name == "flyingshapes3d" else "y"
                print("  picture:", render_scene_flow(p1, p2, fl, os.path.join(out, "scene_flow.png"), up=up))
    return 0


if __name__ == "__main__":
    sys.exit(main())
