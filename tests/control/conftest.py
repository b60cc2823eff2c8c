import numpy as np
import pytest

from tubenerf_flow.control.tube import TubeConfig, TubeDesign, design_tube


@pytest.fixture(scope="session")
def design() -> TubeDesign:
    """The default design with a smaller (2000 × 100) Monte Carlo to keep the suite fast."""
    return design_tube(TubeConfig(mc_trajectories=2000, seed=0))


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)
