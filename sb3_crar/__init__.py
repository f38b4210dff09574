"""sb3-crar: CRAR (Combined Reinforcement learning via Abstract Representations) for Stable-Baselines3."""

import crar_envs  # noqa: F401  (registers the CRAR/... environments)

from sb3_crar.crar import CRAR, NonFiniteLossError
from sb3_crar.policies import CnnPolicy, CRARPolicy, MlpPolicy

__version__ = "0.1.0"

__all__ = ["CRAR", "CRARPolicy", "CnnPolicy", "MlpPolicy", "NonFiniteLossError", "__version__"]
