"""Fig. 5 and Fig. 8 of a run draw the support polygon's area: the logged
contact polygon of largest area (both soles flat), not the sliver of the
first samples before the contact settles."""

import numpy as np
import pytest

from icub_teleop.app.plots import (
    com_zmp_figure,
    polygon_outline,
    shoelace_area,
    zmp_figure,
)
from icub_teleop.balance.monitor import SLICES, STATE_SIZE
from icub_teleop.geometry import polygon

# the soles' corners (models/icub.yaml: x in [-0.04, 0.11], half width 0.027)
# at the start posture's feet, y = +-0.068 m
CORNERS = np.array([[x, y0 + s * 0.027] for y0 in (0.068, -0.068) for x in (-0.04, 0.11)
                    for s in (-1, 1)])


def _logged(points_rows):
    V = np.full((16, len(points_rows)), np.nan)
    for k, pts in enumerate(points_rows):
        if pts is not None:
            hull = polygon.convex_hull(np.asarray(pts))
            v = np.asarray(hull.vertices).ravel()
            V[:v.size, k] = v
    return V


def _signals():
    front = CORNERS[CORNERS[:, 0] > 0.1]
    sliver = np.vstack([front[:3], front[2] + [1e-3, 0]])  # the front corners (+1 mm)
    left = CORNERS[CORNERS[:, 1] > 0]
    rows = [None, sliver, sliver] + [CORNERS] * 5 + [left] * 4  # then on one foot
    n = len(rows)
    b = np.zeros((STATE_SIZE, n))
    b[SLICES["p_WCoM"].start + 2] = 0.5
    b[SLICES["polygon_margin_zmp"]] = 0.05
    b[SLICES["polygon_margin_cop"]] = 0.05
    t = np.arange(n) * 0.004
    return {"balance": b, "balance.t": t, "support_polygon": _logged(rows),
            "support_polygon.t": t}, sliver


def _patch_area(ax) -> float:
    (patch,) = ax.patches
    return shoelace_area(patch.get_xy())


def test_outline_is_the_largest_logged_polygon():
    sig, sliver = _signals()
    outline = polygon_outline(sig)
    whole = polygon.area(polygon.convex_hull(CORNERS))
    assert shoelace_area(outline) == pytest.approx(whole, rel=1e-12)
    assert whole == pytest.approx(0.15 * (2 * 0.068 + 2 * 0.027))
    assert shoelace_area(outline) > 50 * polygon.area(polygon.convex_hull(sliver))
    assert np.array_equal(outline[0], outline[-1])  # closed
    assert polygon_outline({"balance": sig["balance"]}) is None


@pytest.mark.parametrize("make", [zmp_figure, com_zmp_figure])
def test_fig5_and_fig8_draw_the_polygon_area(make):
    import matplotlib.pyplot as plt

    sig, _ = _signals()
    fig = make(sig, "test")
    try:
        whole = polygon.area(polygon.convex_hull(CORNERS))
        ground_axes = [fig.axes[0]] if make is zmp_figure else fig.axes[:2]
        for ax in ground_axes:
            assert _patch_area(ax) == pytest.approx(whole, rel=1e-12)
            # the whole sole rectangles are in view, not one vertical line
            x0, x1 = ax.get_xlim()
            y0, y1 = ax.get_ylim()
            assert x0 <= -0.04 and x1 >= 0.11 and y0 <= -0.095 and y1 >= 0.095
    finally:
        plt.close(fig)
