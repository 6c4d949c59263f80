"""The retargeting mapper's CoM clamp and the ZMP corrector's polygon agree:
the mapper keeps its CoM in the support polygon shrunk by the corrector's
margins plus its capture margin, the polygon where a CoM at rest is one the
corrector passes through unchanged."""

import numpy as np
import pytest

from icub_teleop.balance.correction import ZmpCorrection
from icub_teleop.balance.corrector import ZmpCorrectorConfig
from icub_teleop.geometry import polygon
from icub_teleop.retargeting.retargeter import RetargetingConfig, Retargeter, RobotTargets
from icub_teleop.robot.icub import load_robot_config
from icub_teleop.robot.start_posture import load_start_posture
from icub_teleop.robot.station import MakeKinematicPlant


@pytest.fixture(scope="module")
def targets() -> RobotTargets:
    cfg = load_robot_config()
    plant, icub = MakeKinematicPlant(cfg)
    return RobotTargets.from_plant(plant, icub, load_start_posture(cfg.robot))


def _same_polygon(a: polygon.SupportPolygon, b: polygon.SupportPolygon) -> bool:
    """Each convex polygon's vertices on the other's boundary (to 0.1 um):
    the same set of points."""
    return all(abs(float(polygon.signed_distance(q, v))) < 1e-7
               for p, q in ((a, b), (b, a)) for v in np.asarray(p.vertices))


def test_the_mappers_safe_polygon_is_the_correctors_capture_polygon(targets):
    zmp = ZmpCorrectorConfig()
    com = RetargetingConfig().com
    assert com.robot_margin_m == pytest.approx(zmp.margin_m + zmp.capture_margin_m)
    assert com.robot_margin_y_m == pytest.approx(zmp.margin_y_m + zmp.capture_margin_m)
    corr = ZmpCorrection(zmp)
    capture = corr.capture_polygon(corr.shrunk_polygon(targets.support))
    safe = Retargeter(targets).safe_polygon
    assert _same_polygon(safe, capture)
    assert not _same_polygon(safe, polygon.shrink(targets.support, 0.04))


def test_a_mapped_com_at_rest_passes_the_corrector_unchanged_anywhere_in_the_safe_polygon(
        targets):
    """Every CoM the mapper can send, held still, comes out of the corrector
    as it went in (no constraint active); with the mapper's former 4 cm
    disc, the CoMs between 4 and 6 cm from the outer sole edges were pulled
    inwards (the corrector's polygon is 5.5 cm in sideways)."""
    zmp = ZmpCorrectorConfig()
    corr = ZmpCorrection(zmp)
    safe = Retargeter(targets).safe_polygon
    V = np.asarray(safe.vertices)
    rng = np.random.default_rng(0)
    w = rng.dirichlet(np.ones(len(V)), 200)
    points = np.vstack([w @ V, V])  # inside and on the corners
    measured = np.array([0.0, 0.0, 0.49, 0.0, 0.0, 0.0])
    for p in points:
        s = corr.initial_state(p)
        for _ in range(3):
            s = corr.tick(s, p, measured, targets.support)
            assert not s.constraint_active
        assert s.p_WCoM == pytest.approx(p, abs=1e-12)
    old = polygon.shrink(targets.support, 0.04)
    outer = max(np.asarray(old.vertices).tolist(), key=lambda v: abs(v[1]))
    s = corr.initial_state(np.array(outer))
    s = corr.tick(s, np.array(outer), measured, targets.support)
    assert s.constraint_active
