"""AeroNet: batched simulation and learning of UAV aerial base stations in cities."""

from __future__ import annotations

from typing import Any

__version__ = "0.1.0"

__all__ = ["__version__", "load_scenario", "make_env", "make_simulator"]


def load_scenario(path: Any, overrides: Any = ()) -> Any:
    """Load and validate a scenario YAML (see :func:`aeronet.config.load_scenario`)."""
    from aeronet.config import load_scenario as _load

    return _load(path, overrides)


def make_simulator(scenario: Any, num_envs: int = 1, **kwargs: Any) -> Any:
    """Build the batched simulator of a scenario (a path or a loaded config)."""
    from aeronet.core.simulator import Simulator

    return Simulator.from_scenario(scenario, num_envs=num_envs, **kwargs)


def make_env(scenario: Any, **kwargs: Any) -> Any:
    """The PettingZoo ``ParallelEnv`` of a scenario (a path or a loaded config)."""
    from aeronet.envs.parallel import AeroNetParallelEnv

    return AeroNetParallelEnv.from_scenario(scenario, **kwargs)
