import pytest

from icub_teleop.paths import shared_data_dir


@pytest.fixture(scope="session")
def shared_data():
    """Path of ../shared/data (real Xsens recordings); skips without it."""
    d = shared_data_dir()
    if not d.is_dir():
        pytest.skip(f"real recordings not found at {d} (../shared/data is absent)")
    return d
