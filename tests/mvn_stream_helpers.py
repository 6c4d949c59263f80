"""Shared helpers of the MVN stream tests: random-but-valid motions and
frame comparison at float32 precision."""

from __future__ import annotations

import numpy as np

from icub_teleop.motion.model import HumanFrame, HumanMotion, normalize_quaternions

# float32 carries ~7 significant digits; the values below stay within a few
# units (rad, m), degrees within a few hundred.
F32_ATOL = 2e-6


def random_motion(n: int = 30, rate_hz: float = 60.0, seed: int = 0,
                  source: str = "test:random") -> HumanMotion:
    """n samples of random but valid data (unit quaternions, finite values)."""
    rng = np.random.default_rng(seed)
    return HumanMotion(
        t=np.arange(n) / rate_hz,
        joint_angles=rng.uniform(-np.pi / 2, np.pi / 2, (n, 22, 3)),
        p_WS=rng.uniform(-1.0, 2.0, (n, 23, 3)),
        quat_WS=normalize_quaternions(rng.normal(size=(n, 23, 4))),
        p_WCoM=rng.uniform(-1.0, 2.0, (n, 3)),
        source=source, rate_hz=rate_hz)


def assert_frame_equal(got: HumanFrame, want: HumanFrame, *, index: int | None = None,
                       t_atol: float = 0.5e-3) -> None:
    """Equal to float32 precision; t to the 1 ms time-code resolution."""
    np.testing.assert_allclose(got.joint_angles, want.joint_angles, rtol=0, atol=F32_ATOL)
    np.testing.assert_allclose(got.p_WS, want.p_WS, rtol=0, atol=F32_ATOL)
    np.testing.assert_allclose(got.quat_WS, want.quat_WS, rtol=0, atol=F32_ATOL)
    np.testing.assert_allclose(got.p_WCoM, want.p_WCoM, rtol=0, atol=F32_ATOL)
    assert abs(got.t - want.t) <= t_atol + 1e-9
    if index is not None:
        assert got.index == index
