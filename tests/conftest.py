import os

import pytest

# Under pytest-xdist (`-n auto`) the workers share the cores: torch's and OpenMP's default of
# one thread per core in each worker (and in the CLI runs the tests start) oversubscribes
# them, and OpenMP's spin-waits make that far slower than running the tests one by one.
if "PYTEST_XDIST_WORKER_COUNT" in os.environ and "OMP_NUM_THREADS" not in os.environ:
    workers = int(os.environ["PYTEST_XDIST_WORKER_COUNT"])
    os.environ["OMP_NUM_THREADS"] = str(max(1, (os.cpu_count() or 1) // workers))

import rimbench  # noqa: E402,F401  (picks the headless GL backend before any test imports mujoco)


@pytest.fixture(autouse=True, scope="session")
def _isolated_cache(tmp_path_factory):
    """Tests never read or write the user's rimbench cache."""
    mp = pytest.MonkeyPatch()
    mp.setenv("RIMBENCH_CACHE", str(tmp_path_factory.mktemp("rimbench_cache")))
    yield
    mp.undo()


@pytest.fixture(scope="session")
def encoder_file(tmp_path_factory):
    """A tiny frozen small-cnn encoder file (16 + 16 features) for demo and training tests."""
    from rimbench.policies.encoders import SmallCNNConfig, SmallCNNEncoder

    cfg = SmallCNNConfig(rgb_channels=(8, 8, 16, 16, 16), depth_channels=(8, 8, 8, 16, 16),
                         rgb_dim=16, depth_dim=16, input_size=(30, 40))
    path = tmp_path_factory.mktemp("enc") / "tiny-encoder.safetensors"
    SmallCNNEncoder(cfg, seed=3).save(path)
    return str(path)
