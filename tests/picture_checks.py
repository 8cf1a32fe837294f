"""What a saved picture shows: its size in pixels and where its paper colours are.

The pictures draw clouds in pure hues (red, green, blue, possibly blended with the white background
by transparency), so a pixel is counted as one of them when that channel exceeds both others by a
clear margin; grey axes, black text and white paper count as none.
"""

import matplotlib.image as mpimg
import numpy as np


def read_rgb(path) -> np.ndarray:
    """(H, W, 3) float colours in [0, 1] of a PNG file."""
    image = mpimg.imread(str(path))
    assert image.ndim == 3 and image.shape[-1] in (3, 4), f"{path}: not an RGB(A) picture"
    return image[..., :3].astype(np.float64)


def hue_masks(rgb: np.ndarray, margin: float = 0.25) -> dict[str, np.ndarray]:
    """(H, W) boolean masks of the red, green and blue pixels of an (H, W, 3) picture."""
    out = {}
    for k, name in enumerate(("red", "green", "blue")):
        others = np.delete(rgb, k, axis=-1).max(-1)
        out[name] = rgb[..., k] - others > margin
    return out


def centroid(mask: np.ndarray) -> np.ndarray:
    """(row, column) mean position of the True pixels of a (H, W) mask."""
    rows, cols = np.nonzero(mask)
    assert len(rows), "no pixel of this colour"
    return np.array([rows.mean(), cols.mean()])
