"""orepack: an autonomous ore-packing lab (library part; no web imports).

Importing the package registers the Gymnasium environment ``orepack/OrePack-v0`` (without
importing torch: the entry point is loaded by ``gym.make``)::

    import gymnasium as gym
    import orepack

    gym.register_envs(orepack)  # optional: keeps linters from dropping the import
    env = gym.make("orepack/OrePack-v0", library="library1", instance="S-10-1")
"""

__version__ = "0.1.0"

#: The Gymnasium id of :class:`orepack.env.OrePackEnv`.
ENV_ID = "orepack/OrePack-v0"

__all__ = ["ENV_ID", "__version__"]


def _register() -> None:
    import gymnasium as gym

    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point="orepack.env:OrePackEnv")


_register()
