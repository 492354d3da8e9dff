"""panohair.strands.fields.surface_distance: a distance whatever the steepness of the field."""

import numpy as np

from panohair.extract.mesh import grid_axis
from panohair.strands.fields import surface_distance


def test_surface_distance_is_the_distance_to_the_zero_set_for_any_gradient():
    # A sphere of radius 0.3 whose field is k·(|x| − r): |field| is a distance only for k = 1.
    ax = grid_axis(61, 0.5)
    h = float(ax[1] - ax[0])
    x, y, z = np.meshgrid(ax, ax, ax, indexing="ij")
    true = (np.sqrt(x**2 + y**2 + z**2) - 0.3).astype(np.float32)
    unit = surface_distance(true, h)
    assert unit.shape == true.shape and unit.dtype == np.float32 and (unit >= 0).all()
    err = np.abs(unit - np.abs(true))
    assert err.max() < h and np.median(err) < 0.1 * h  # sub-voxel everywhere
    for k in (0.3, 12.0):
        assert np.abs(surface_distance(k * true, h) - unit).max() < 1e-3 * h  # steepness-free
        assert np.abs(np.abs(k * true) - np.abs(true)).max() > 10 * h  # unlike |field|


def test_surface_distance_without_a_surface_is_the_lattice_diagonal():
    d = surface_distance(np.ones((4, 5, 6), np.float32), 0.1)
    assert np.allclose(d, 0.1 * np.sqrt(4**2 + 5**2 + 6**2))
