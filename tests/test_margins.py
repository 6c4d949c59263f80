"""The retargeting mapper's CoM clamp and the ZMP corrector's polygon agree:
the mapper keeps its CoM in the support polygon shrunk by the corrector's
margins (its ZMP polygon), where a CoM at rest is balanced by the
corrector's own criterion."""

import numpy as np
import pytest

from icub_teleop.balance.correction import ZmpCorrection
from icub_teleop.balance.corrector import ZmpCorrectorConfig
from icub_teleop.geometry import polygon
from icub_teleop.retargeting.retargeter import (
    Retargeter,
    RetargetingConfig,
    RobotTargets,
)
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


def test_the_mappers_safe_polygon_is_the_correctors_zmp_polygon(targets):
    zmp = ZmpCorrectorConfig()
    com = RetargetingConfig().com
    assert (com.robot_margin_m, com.robot_margin_y_m) == (zmp.margin_m, zmp.margin_y_m)
    corr = ZmpCorrection(zmp)
    safe = Retargeter(targets).safe_polygon
    assert _same_polygon(safe, corr.shrunk_polygon(targets.support))
    # the former clamp, a 4 cm disc, reached 1.5 cm further out sideways
    assert not _same_polygon(safe, polygon.shrink(targets.support, 0.04))


def test_a_mapped_com_at_rest_is_one_the_corrector_holds(targets):
    """Every CoM the mapper can send, held still: from the capture margin
    inside the safe polygon's boundary on the corrector passes it through
    unchanged (no constraint active); on the boundary it moves it by at most
    the capture margin. With the mapper's former 4 cm disc, CoMs 4 cm from
    the outer sole edges, 1.5 cm past the corrector's polygon, were pulled in
    by more."""
    zmp = ZmpCorrectorConfig()
    corr = ZmpCorrection(zmp)
    safe = Retargeter(targets).safe_polygon
    inner = corr.capture_polygon(corr.shrunk_polygon(targets.support))
    measured = np.array([0.0, 0.0, 0.49, 0.0, 0.0, 0.0])

    def hold(p, ticks):
        s = corr.initial_state(p)
        states = []
        for _ in range(ticks):
            s = corr.tick(s, p, measured, targets.support)
            states.append(s)
        return states

    rng = np.random.default_rng(0)
    V = np.asarray(inner.vertices)
    for p in np.vstack([rng.dirichlet(np.ones(len(V)), 200) @ V, V]):
        states = hold(p, 3)
        assert not any(s.constraint_active for s in states)
        assert states[-1].p_WCoM == pytest.approx(p, abs=1e-12)
    for p in np.asarray(safe.vertices):
        c = hold(p, 1500)[-1].p_WCoM
        assert np.linalg.norm(c - p) <= np.sqrt(2) * zmp.capture_margin_m + 1e-6
    old = polygon.shrink(targets.support, 0.04)
    outer = np.array(max(np.asarray(old.vertices).tolist(), key=lambda v: abs(v[1])))
    c = hold(outer, 1500)[-1].p_WCoM
    assert np.linalg.norm(c - outer) > 0.01
