import pytest

import rimbench  # noqa: F401  (picks the headless GL backend before any test imports mujoco)


@pytest.fixture(autouse=True, scope="session")
def _isolated_cache(tmp_path_factory):
    """Tests never read or write the user's rimbench cache."""
    mp = pytest.MonkeyPatch()
    mp.setenv("RIMBENCH_CACHE", str(tmp_path_factory.mktemp("rimbench_cache")))
    yield
    mp.undo()
