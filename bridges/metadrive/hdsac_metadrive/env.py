"""The real MetaDrive safety env, headless, with the lidar-state observation."""

from __future__ import annotations

import logging
from typing import Any, Dict, Optional

log = logging.getLogger("hdsac_metadrive")

#: MetaDrive's `test` seeds as PVP evaluates them (held out from the training seeds 100..).
TEST_START_SEED = 1000
#: The first training seed, as the native `train` set (100..=119, `hdsac sim --scenarios train`).
TRAIN_START_SEED = 100


def allow_offline() -> None:
    """Lets MetaDrive run without internet.

    No metadrive-simulator wheel ships `metadrive/assets/`; the first `env.reset()` calls
    `BaseEngine.try_pull_asset()`, which downloads assets.zip and fails offline. The assets are
    only read for rendering (and `use_mesh_terrain=True`); with `use_render=False` and the
    lidar-state observation nothing reads them, so skipping the download is safe.
    """
    from metadrive.engine.base_engine import BaseEngine

    BaseEngine.try_pull_asset = staticmethod(lambda: None)


def env_config(
    *,
    start_seed: int,
    num_scenarios: int,
    traffic_density: Optional[float],
    horizon: int,
    accident_prob: Optional[float] = None,
    extra: Optional[Dict[str, Any]] = None,
) -> Dict[str, Any]:
    """SafeMetaDriveEnv config: headless, lidar-state observation, horizon always set (MetaDrive's
    default `None` lets an agent pushing against an object drive forever)."""
    if horizon <= 0:
        raise ValueError("horizon must be > 0")
    if num_scenarios <= 0:
        raise ValueError("num_scenarios must be > 0")
    cfg: Dict[str, Any] = dict(extra or {})
    for k in ("use_render", "image_observation"):
        if cfg.get(k):
            raise ValueError(f"{k}=True is not supported: the bridge runs headless without assets")
    cfg.update(
        use_render=False,
        image_observation=False,
        start_seed=start_seed,
        num_scenarios=num_scenarios,
        horizon=horizon,
        log_level=cfg.get("log_level", logging.WARNING),
    )
    if traffic_density is not None:
        cfg["traffic_density"] = traffic_density
    if accident_prob is not None:
        cfg["accident_prob"] = accident_prob
    return cfg


def make_env(config: Dict[str, Any]):
    """A SafeMetaDriveEnv (one per process: MetaDrive's engine is a singleton)."""
    allow_offline()
    from metadrive.envs.safe_metadrive_env import SafeMetaDriveEnv

    env = SafeMetaDriveEnv(config)
    return env
