"""A check for generated figures (importable by the tests): the right size, and not blank."""

from __future__ import annotations

import numpy as np


def assert_figure(path, min_px=(400, 300), min_colours=16) -> np.ndarray:
    """Open the PNG at ``path``; assert its size, that it varies (pixel std) and has many distinct colours."""
    import matplotlib.image as mpimg

    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[1] >= min_px[0] and img.shape[0] >= min_px[1], (path, img.shape)
    rgb = img[..., :3]
    if rgb.dtype != np.uint8:
        rgb = np.round(rgb * 255).astype(np.uint8)
    assert float(np.std(rgb / 255.0)) > 0.02, f"{path}: (nearly) blank"
    colours = len(np.unique(rgb.reshape(-1, 3), axis=0))
    assert colours >= min_colours, f"{path}: only {colours} distinct colours"
    return rgb
