"""Gymnasium adapter: ``import qavoid.gym`` registers ``qavoid/Urban-v0`` (the train town),
``qavoid/UrbanTest-v0`` (the test town) and ``qavoid/UrbanTowns-v0`` (a pool of 16 random towns,
layout seeds 0-15, with the progress reward: the library's recipe for a driver that generalises).

Only this module imports gymnasium (a ``dev`` extra), so the core stays numpy-only::

    import gymnasium
    import qavoid.gym  # registers the environments
    env = gymnasium.make("qavoid/Urban-v0", sensors=5)

The environment is a thin wrapper over :class:`qavoid.World`; every keyword of ``World``
(``sensors``, ``render_mode`` and the options) passes through ``gymnasium.make``.
"""

try:
    import gymnasium
    from gymnasium import spaces
except ImportError as exc:  # pragma: no cover - depends on the environment
    raise ImportError("qavoid.gym needs gymnasium: pip install \"qavoid[gym]\" (or pip install gymnasium)") from exc

import numpy as np

from qavoid import checks
from qavoid.world import World


class UrbanEnv(gymnasium.Env):
    """:class:`qavoid.World` as a ``gymnasium.Env`` (see World's docstring for the spec)."""

    metadata = dict(World.metadata)

    def __init__(self, layout="train", sensors=7, render_mode=None, **options):
        self.world = World(layout=layout, sensors=sensors, render_mode=render_mode, **options)
        self.render_mode = render_mode
        self.observation_space = spaces.Box(0.0, 1.0, shape=(self.world.obs_dim,), dtype=np.float32)
        self.action_space = spaces.Discrete(self.world.n_actions)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        # the World keeps its own seeded generator; seed it from Gymnasium's on the first reset
        if seed is None and not hasattr(self, "_seeded"):
            seed = int(self.np_random.integers(2**31))
        self._seeded = True
        return self.world.reset(seed=seed, options=options)

    def step(self, action):
        # Discrete(4) holds the integers 0..3 (numpy integers and 0-d integer arrays too), not
        # 2.7 or True: refuse what action_space.contains refuses instead of rounding it
        return self.world.step(checks.action("action", action, self.world.n_actions))

    def render(self):
        return self.world.render()

    def close(self):
        self.world.close()


for _id, _kwargs in (("qavoid/Urban-v0", {"layout": "train"}), ("qavoid/UrbanTest-v0", {"layout": "test"}),
                     ("qavoid/UrbanTowns-v0", {"layout": "random", "towns": 16, "reward": "progress"})):
    if _id not in gymnasium.registry:
        gymnasium.register(id=_id, entry_point="qavoid.gym:UrbanEnv", kwargs=_kwargs)
