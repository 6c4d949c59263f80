import pytest
from hypothesis import settings

from icub_teleop.paths import shared_data_dir

# No wall-clock bound in a test: Hypothesis's default 200 ms deadline per
# example is one, and on this shared machine, whose speed moves by 2-5x, it
# would fail correct code. The tests that set their own settings keep them.
settings.register_profile("icub_teleop", deadline=None)
settings.load_profile("icub_teleop")


@pytest.fixture(scope="session")
def shared_data():
    """Path of ../shared/data (real Xsens recordings); skips without it."""
    d = shared_data_dir()
    if not d.is_dir():
        pytest.skip(f"real recordings not found at {d} (../shared/data is absent)")
    return d
