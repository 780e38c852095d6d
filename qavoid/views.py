"""What a World shows besides its step: its town drawn, and what an HC-SR04 on the bonnet reads.

:class:`EngineViews` holds the methods :class:`qavoid.engine.Engine` inherits for them; the
drawing itself is :mod:`qavoid.render` (pygame, imported when the first frame is drawn).
"""
import numpy as np

from qavoid.kinematics import front


class EngineViews:
    """Drawing (``_draw``, ``mover_drawing``, ``close``) and ``front_distance_m`` of the engine."""

    def front_distance_m(self, car=0):
        """Distance straight ahead of car ``car``'s front bumper, metres, through a 15-degree cone.

        What an HC-SR04 on the bonnet would measure (used by :mod:`qavoid.pi`'s simulation).
        """
        if self._poses is None:
            raise RuntimeError("call reset() before front_distance_m()")
        x, y, h = self._poses[car]
        origin = np.array([front(x, y, h, self.car_length)])
        cone = np.radians([-7.5, 0.0, 7.5])
        d = self.scene.cast(self.towns.shift(origin, self._town[car:car + 1]), h + cone[None, :]).min()
        if self._movers is not None:
            rows = np.array([car])
            d = min(d, self._movers.cast(origin, np.array([h]), cone, self.max_range, rows).min())
        return float(d)

    def _draw(self, hud=None):
        """Draw car 0's town with the cars in it (see World.render)."""
        from qavoid.render import Renderer

        if self.render_mode is None:
            raise RuntimeError(f'render() needs render_mode="rgb_array" or "human" when the '
                               f'{type(self).__name__} is made')
        if self._poses is None:
            raise RuntimeError("call reset() before render()")
        town = int(self._town[0])
        if town not in self._renderers:
            if len(self._renderers) >= 4:         # a pool's towns: keep a few drawn
                self.close()
            self._renderers[town] = Renderer(self.towns.layouts[town], self.options["px_per_m"],
                                             window=self.render_mode == "human",
                                             fps=self.metadata["render_fps"], view_m=self.options["view_m"])
        here = self._town == town
        return self._renderers[town].draw(self._poses[here], self.sensor_angles, self._distances[here],
                                          self.car_length, self.car_width, hud=hud, **self.mover_drawing())

    def mover_drawing(self):
        """The renderer's keywords for car 0's movers ({} without traffic)."""
        if self._movers is None:
            return {}
        from qavoid.roads import CAR_LENGTH_M, CAR_WIDTH_M
        from qavoid.traffic import PEDESTRIAN_RADIUS_M

        return {"movers": self._movers.poses()[0], "n_traffic": self._movers.nc,
                "mover_size": (CAR_LENGTH_M, CAR_WIDTH_M, PEDESTRIAN_RADIUS_M)}

    def close(self):
        """Release the renderers (and close their windows in "human" mode)."""
        for renderer in self._renderers.values():
            renderer.close()
        self._renderers = {}
