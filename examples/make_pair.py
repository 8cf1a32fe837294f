"""Write the README's example pair, or check a registration of it against the truth.

    python examples/make_pair.py                                  # -> toilet_mesh.stl, toilet_scan.ply
    python examples/make_pair.py --check examples/toilet_transform.txt

The pair: a SynthShapes40 toilet (a category no shipped model was trained on) as a mesh in
millimetres, and a partial, noisy scan of it in another pose: 3000 points sampled independently
of the mesh, of which the 80 % nearest to one point are kept (the far side is missing), moved by
Euler angles (-30, 40, -15) degrees and a shift of (120, -60, 90) mm, with 1 mm of Gaussian noise.
The true motion is written to ``toilet_true_transform.txt``; ``--check`` compares a registration's
4 x 4 transform (as ``register --transform`` writes it) with it.
"""

import argparse
from pathlib import Path

import numpy as np

from metareg.data import euler_to_matrix, make_mesh
from metareg.io import write_points
from metareg.refine import rotation_angle_deg

here = Path(__file__).resolve().parent


def make() -> None:
    rng = np.random.default_rng(7)
    mesh = make_mesh("toilet", rng)
    mesh.vertices = (mesh.vertices - mesh.vertices.mean(0)) * 400.0  # about 0.3 m across, in mm
    mesh.export(here / "toilet_mesh.stl")
    scan, _ = mesh.sample(3000, return_index=True)
    d = np.linalg.norm(scan - scan[rng.integers(len(scan))], axis=1)
    scan = scan[np.sort(np.argsort(d)[: int(0.8 * len(scan))])]
    R = euler_to_matrix(*np.deg2rad([-30.0, 40.0, -15.0]))
    t = np.array([120.0, -60.0, 90.0])
    moved = scan @ R.T + t
    write_points(here / "toilet_scan.ply", moved + rng.normal(0, 1.0, moved.shape))
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    np.savetxt(here / "toilet_true_transform.txt", T, fmt="%.12g", header="true motion, mesh -> scan")
    print(
        "wrote", here / "toilet_mesh.stl", here / "toilet_scan.ply", "and", here / "toilet_true_transform.txt"
    )


def check(path: Path) -> None:
    T, truth = np.loadtxt(path), np.loadtxt(here / "toilet_true_transform.txt")
    angle = rotation_angle_deg(T[:3, :3].T @ truth[:3, :3])
    shift = np.linalg.norm(T[:3, 3] - truth[:3, 3])
    print(
        f"{path}: rotation error {angle:.3f} deg, translation error {shift:.2f} mm "
        f"(true rotation {rotation_angle_deg(truth[:3, :3]):.1f} deg)"
    )


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--check", type=Path, help="a 4 x 4 transform file to compare with the true motion")
    a = p.parse_args()
    check(a.check) if a.check else make()
