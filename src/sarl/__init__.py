"""sarl: distraction-robust reinforcement learning from pixels (SAR and its baselines).

Importing sarl registers the Gymnasium ids ``sarl/<domain>-<task>-v0`` and
``sarl/<domain>-<task>-<difficulty>-v0`` (:func:`sarl.envs.gym.register_envs`;
string entry points: MuJoCo and dm_control are imported only when an env is made).
"""

__version__ = "0.1.0"

from sarl.envs.gym import register_envs as _register_envs  # noqa: E402

_register_envs()
