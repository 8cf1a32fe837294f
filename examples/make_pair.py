"""Write the README's example pair: a SynthShapes40 toilet (an unseen category for the shipped model)
as a mesh in millimetres, and a rotated, shifted and independently sampled scan of it.

    python examples/make_pair.py            # -> examples/toilet_mesh.stl, examples/toilet_scan.ply
"""

from pathlib import Path

import numpy as np

from metareg.data import euler_to_matrix, make_mesh
from metareg.io import write_points

here = Path(__file__).resolve().parent
rng = np.random.default_rng(7)
mesh = make_mesh("toilet", rng)
mesh.vertices = (mesh.vertices - mesh.vertices.mean(0)) * 400.0  # about 0.3 m across, in mm
mesh.export(here / "toilet_mesh.stl")
scan, _ = mesh.sample(3000, return_index=True)
R = euler_to_matrix(*np.deg2rad([20.0, 35.0, 10.0]))
moved = scan @ R.T + np.array([120.0, -60.0, 90.0])
write_points(here / "toilet_scan.ply", moved + rng.normal(0, 1.0, moved.shape))
print("wrote", here / "toilet_mesh.stl", "and", here / "toilet_scan.ply")
