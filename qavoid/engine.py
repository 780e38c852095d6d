"""The engine of World and BatchWorld: N cars stepped together, one implementation of everything.

:class:`Engine` holds the towns (:mod:`qavoid.towns`), the sensor fan, the car model and the
cars' state; :meth:`Engine.advance` is *the* step: motion (:mod:`qavoid.kinematics`), the
crash test, sensing, counters and truncation, for (N,) arrays, and restarts the ended cars
in the same call when asked to (what a BatchWorld does). A World is a batch of one that
does not restart its car: its ``step`` and ``reset`` call the engine and unwrap row 0.

The cars' state, the same for one car or many: ``_poses`` (N, 3) x, y, heading in their own
town's coordinates (None before the first reset), ``_town`` (N,) their towns' indices,
``_steps`` (N,) int64, ``_distances`` (N, n_sensors) metres, ``_done`` (N,) bool, and with
``obs_history`` k > 1 ``_history`` (N, k, n_sensors). With traffic, :class:`qavoid.traffic.Movers`
(row i the movers of car i) join the Scene's shapes in sensing and the crash test, and move
before the cars do.
"""
import math

import numpy as np

from qavoid import checks, worldstate
from qavoid.actions import (COLLISION_NAMES, CRASH_BORDER, CRASH_OBSTACLE, NO_CRASH, Action,
                            check_actions)
from qavoid.kinematics import arc, arc_constants, front, pieces_of
from qavoid.layouts import BORDER, LAYOUT_NAMES, OBSTACLE
from qavoid.options import check_options, check_sensors
from qavoid.rewards import REWARD_CRASH, step_reward
from qavoid.towns import shared_towns
from qavoid.views import EngineViews

# crash code by shape kind; the last entry is also index -1, "nothing hit" (one lookup)
_CODE_OF_KIND = np.zeros(max(BORDER, OBSTACLE) + 2, dtype=np.int8)
_CODE_OF_KIND[BORDER], _CODE_OF_KIND[OBSTACLE] = CRASH_BORDER, CRASH_OBSTACLE


class Engine(worldstate.EngineState, EngineViews):
    """The town(s), the sensors, the car model and N cars' state (see the module docstring).

    Its plain state (``state_dict``, ``load_state_dict``) is :class:`qavoid.worldstate.EngineState`'s,
    its drawing and front distance :class:`qavoid.views.EngineViews`'.
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 10}

    def __init__(self, layout, sensors, n_cars, seed, render_mode, options):
        seed = checks.seed("seed", seed)
        if not isinstance(layout, str) or layout not in LAYOUT_NAMES:
            raise ValueError(f"layout must be one of {LAYOUT_NAMES}, got {layout!r}")
        if render_mode not in (None, "rgb_array", "human"):
            raise ValueError(f"render_mode must be None, 'rgb_array' or 'human', got {render_mode!r}")
        opts = check_options(options, layout)
        self.options = opts
        self.layout_name = layout
        self.render_mode = render_mode
        self.sensor_angles = check_sensors(sensors)
        self.n_sensors = len(self.sensor_angles)
        self.obs_history = opts["obs_history"]
        self.obs_dim = self.n_sensors * self.obs_history
        self.n_actions = len(Action)
        for name in ("dt", "speed", "turn_rate", "max_range", "max_steps", "car_length",
                     "car_width", "noise_std", "reward_reverse", "reward"):
            setattr(self, name, opts[name])
        self.towns = shared_towns(layout, opts["layout_seed"], opts["towns"], self.max_range,
                           self.car_length, self.car_width)
        self.n_towns = self.towns.n
        self.layout = self.towns.layouts[0]
        self.scene = self.towns.scene
        k = opts["rays_per_sensor"]
        half_cone = math.radians(opts["cone_deg"]) / 2
        spread = np.linspace(-half_cone, half_cone, k) if k > 1 else np.zeros(1)
        # Each sensor's cone is k rays relative to the heading. Neighbouring cones can share an
        # edge ray (with 7 sensors, 45 + 7.5 = 60 - 7.5 deg), so cast each distinct direction
        # once: _ray_offsets (U,) are the distinct directions, _ray_of (n_sensors, k) says which
        # of them each cone ray is (7 sensors x 3 rays: 17 casts instead of 21).
        cone_rays = np.round(self.sensor_angles[:, None] + spread[None, :], 12)
        self._ray_offsets, ray_of = np.unique(cone_rays, return_inverse=True)
        self._ray_of = ray_of.reshape(self.n_sensors, k)
        # per-action forward speed (m/s), yaw rate (rad/s), the arc's constants and reward
        v = np.array([self.speed, -self.speed, self.speed, self.speed])
        w = np.array([0.0, 0.0, self.turn_rate, -self.turn_rate])
        self._action_arcs = self._arcs(v, w)
        # the step tables of each action as arrays of one: one car's step gathers nothing
        self._one_arcs = [tuple(t[a:a + 1] for t in self._action_arcs) for a in range(len(Action))]
        self._n = int(n_cars)
        self._movers = None
        self._rng = np.random.default_rng(seed)
        # the noise-free readings at every start pose: a reset looks them up instead of casting
        self._start_front, fan = self.towns.start_fan(self._ray_offsets)
        self._start_distances = self._per_sensor(fan)
        if opts["traffic"] or opts["pedestrians"]:
            from qavoid.traffic import Movers

            self._movers = Movers(self.layout, opts["traffic"], opts["pedestrians"], self._n)
        self._renderers = {}
        self._poses = None
        self._distances = None
        self._history = None
        self._town = np.zeros(self._n, dtype=np.int64)
        self._steps = np.zeros(self._n, dtype=np.int64)
        self._done = np.zeros(self._n, dtype=bool)

    def _arcs(self, v, w):
        """The step tables (chord, half turn, turn, pieces, reward), (k,) each, of speeds ``v``
        (m/s) and yaw rates ``w`` (rad/s) (k,): what :meth:`advance` takes, row by row."""
        pieces = pieces_of(v, w, self.dt, self.car_length)
        chord, half_turn, turn = arc_constants(v, w, self.dt / pieces)
        reward = np.asarray(step_reward(self.reward, v, w, self.dt, self.speed, self.turn_rate,
                                        self.reward_reverse), dtype=np.float64)
        return chord, half_turn, turn, pieces, reward

    # -- sensing and the crash test ----------------------------------------------------------
    def _sense(self, origins, headings, rows=None, noisy=True):
        """Sensor readings in metres, (k, n_sensors) float64, of cars ``rows`` (k,) (default:
        every car, in order) whose front bumpers are at ``origins`` (k, 2), heading ``headings``."""
        towns = self._town if rows is None else self._town[rows]
        d = self.scene.cast_fan(self.towns.shift(origins, towns), headings, self._ray_offsets)
        if self._movers is not None:
            d = np.minimum(d, self._movers.cast(origins, headings, self._ray_offsets, self.max_range, rows))
        d = self._per_sensor(d)
        return self._add_noise(d) if noisy else d

    def _per_sensor(self, d):
        """Readings (k, n_sensors) from the distances (k, n_rays) of the distinct rays: each
        sensor reads the least of its cone's rays."""
        return d[:, self._ray_of].min(axis=2)

    def _add_noise(self, d):
        """``d`` plus seeded Gaussian noise of ``noise_std`` metres, clipped to [0, max_range]."""
        return self._with_noise(d, self._noise(d.shape))

    def _noise(self, shape):
        """The seeded Gaussian noise for readings of ``shape`` (None when noise_std is 0)."""
        return self._rng.normal(0.0, self.noise_std, shape) if self.noise_std > 0 else None

    def _with_noise(self, d, noise):
        """Readings ``d`` plus ``noise`` (from :meth:`_noise`), clipped to [0, max_range]."""
        return d if noise is None else np.clip(d + noise, 0.0, self.max_range)

    def _crash_code(self, centres, headings, rows=None):
        """0 no crash, 1 obstacle, 2 border, 3 vehicle, 4 pedestrian, (k,) int8, for the bodies
        of cars ``rows`` (default: every car) at ``centres`` (k, 2) heading ``headings`` (k,);
        the static town counts first."""
        code = self._static_code(centres, headings, rows)
        if self._movers is not None:
            hit = self._movers.collide(centres[:, 0], centres[:, 1], headings, self.car_length,
                                       self.car_width, rows)
            code = np.where((code == NO_CRASH) & (hit > 0), hit + CRASH_BORDER, code).astype(np.int8)
        return code

    def _static_code(self, centres, headings, rows=None):
        """The crash codes of the town alone: 0 no crash, 1 obstacle, 2 border."""
        towns = self._town if rows is None else self._town[rows]
        kind = self.scene.collide_boxes(self.towns.shift(centres, towns), headings,
                                        self.car_length, self.car_width)
        return _CODE_OF_KIND[kind]

    def _drive(self, poses, chord, half_turn, turn, pieces):
        """Move the cars along their arcs, each stopped at the first piece whose body hits.

        ``poses`` (N, 3) is updated in place; ``chord``, ``half_turn``, ``turn`` (N,) are
        one piece's arc constants and ``pieces`` (N,) ints how many pieces make the step.
        Returns the (N,) int8 crash codes (see :meth:`_crash_code`).
        """
        if (pieces[0] if len(pieces) == 1 else pieces.max()) == 1:   # one piece each: the whole step at once
            x, y, h = arc(poses[:, 0], poses[:, 1], poses[:, 2], chord, half_turn, turn)
            poses[:, 0], poses[:, 1], poses[:, 2] = x, y, h
            return self._crash_code(poses[:, :2], h)
        code = np.zeros(len(poses), dtype=np.int8)
        for piece in range(int(pieces.max())):
            i = np.flatnonzero((piece < pieces) & (code == NO_CRASH))
            x, y, h = arc(poses[i, 0], poses[i, 1], poses[i, 2], chord[i], half_turn[i], turn[i])
            poses[i, 0], poses[i, 1], poses[i, 2] = x, y, h
            code[i] = self._crash_code(np.stack([x, y], axis=1), h, i)
        return code

    # -- starts ----------------------------------------------------------------------------
    def _start(self, rows):
        """New episodes for cars ``rows`` (k,): their start poses (k, 3) and readings (k, n_sensors),
        their towns set.

        A start is drawn from the pool (see :meth:`qavoid.towns.Towns.draw_starts`) and its
        readings looked up, not cast. With traffic the movers of those cars are drawn first
        (see :meth:`_start_movers`), and the start is the first of 8 drawn from the pool with
        no other car within 10 m and no pedestrian within 4 m (or the clearest of them); the
        movers' rays are cast.
        """
        if self._movers is None:
            start = self.towns.draw_starts(self._rng, len(rows))
            self._town[rows] = self.towns.start_town[start]
            return self.towns.starts[start], self._add_noise(self._start_distances[start])
        start, origins = self._start_in_traffic(rows)
        poses = self.towns.starts[start]
        moving = self._movers.cast(origins, poses[:, 2], self._ray_offsets, self.max_range, rows)
        return poses, self._add_noise(self._start_readings(start, moving))

    def _start_in_traffic(self, rows):
        """Draw anew the movers of cars ``rows`` (k,), then their start poses: (k,) indices
        into the pool, and (k, 2) the sensors' origins there (see :meth:`_start`)."""
        self._start_movers(rows)
        starts = self.towns.starts
        cand = self._rng.integers(len(starts), size=(len(rows), 8))
        clear = self._movers.clearance(rows, starts[cand, 0], starts[cand, 1])
        ok = clear >= 0
        pick = np.where(ok.any(axis=1), ok.argmax(axis=1), clear.argmax(axis=1))
        start = cand[np.arange(len(rows)), pick]
        return start, self._start_front[start]

    def _start_readings(self, start, moving):
        """Noise-free readings (k, n_sensors) at pool poses ``start`` (k,): the town's, looked
        up, and the movers', from their rays' distances ``moving`` (k, n_rays)."""
        return np.minimum(self._start_distances[start], self._per_sensor(moving))

    def _start_movers(self, rows):
        """Draw anew the movers of cars ``rows`` (k,) (nothing without traffic), from the
        World's generator: a car's episode always starts with its movers."""
        if self._movers is not None:
            self._movers.reset(self._rng, rows)

    def reset_cars(self, seed=None, pose=None, town=None):
        """Start every car anew; returns their observations (N, obs_dim) float32.

        ``seed`` reseeds the generator (None continues it). ``pose`` (x, y, heading), for a
        World of one car, places the car by hand in town ``town`` (default 0), after its movers'
        seeded start; else the starts are drawn.
        """
        seed = checks.seed("seed", seed)
        if pose is not None:
            pose, town = self._check_pose(pose, town)
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        rows = np.arange(self._n)
        if pose is None:
            self._poses, self._distances = self._start(rows)
        else:
            self._start_movers(rows)
            self._town[:] = town
            self._poses = pose[None].copy()
            origin = np.stack(front(pose[None, 0], pose[None, 1], pose[None, 2], self.car_length), axis=1)
            self._distances = self._sense(origin, pose[2:])
        self._steps = np.zeros(self._n, dtype=np.int64)
        self._done = np.zeros(self._n, dtype=bool)
        self._start_history()
        return self._obs(self._distances)

    def _check_pose(self, pose, town):
        """``pose`` as a (3,) float64 array on the road of town ``town`` (an int), or ValueError."""
        p = np.asarray(pose, dtype=np.float64) if not isinstance(pose, str) else np.zeros(0)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"options['pose'] must be (x, y, heading) finite numbers, got {pose!r}")
        town = 0 if town is None else checks.integer("options['town']", town, 0)
        if town >= self.n_towns:
            raise ValueError(f"options['town'] must be in 0..{self.n_towns - 1} (the World's towns), got {town}")
        code = int(_CODE_OF_KIND[self.scene.collide_boxes(self.towns.shift(p[None, :2], np.array([town])),
                                                          p[2:], self.car_length, self.car_width)][0])
        self.towns.check_drivable(p, town, code)   # movers move: not refused
        return p, town

    # -- the step: every car at once ---------------------------------------------------------
    def reset_batch(self, seed=None):
        """Start every car anew: ``(obs (N, obs_dim) float32, info)`` (what BatchWorld.reset gives)."""
        obs = self.reset_cars(seed)
        info = {"distances": self._distances.copy(), "poses": self._poses.copy(), "town": self._town.copy()}
        if self._movers is not None:
            info["movers"] = self._movers.poses()
        return obs, info

    def step_batch(self, actions, check=True):
        """Step every car by its action ((N,) ints), restarting the ended ones (BatchWorld.step).

        What training drives a World or a BatchWorld with: the same engine step as World.step.
        ``check=False`` takes ``actions`` as an (N,) int64 array of valid actions without
        checking it (what an agent's ``act_batch`` returns; ``train`` passes them so).
        """
        if self._poses is None:
            raise RuntimeError("call reset() before step()")
        return self.advance(action_arcs_of(self, actions, check), autoreset=True)

    def advance(self, arcs, autoreset):
        """Step every car along its arc; the one step of World and BatchWorld.

        ``arcs`` = (chord, half_turn, turn, pieces, reward), (N,) each (see :meth:`_arcs`).
        With ``autoreset`` the cars whose episode ended start anew in the same call (their
        new start in the returned ``obs``); without, they stay where they ended.
        Returns ``(obs, rewards, terminated, truncated, info)`` as :meth:`BatchWorld.step`.
        """
        chord, half_turn, turn, pieces, reward = arcs
        if self._movers is not None:
            self._movers.step(self.dt)
        p = self._poses
        code = self._drive(p, chord, half_turn, turn, pieces)
        h = p[:, 2]
        origins = np.empty((len(p), 2))
        origins[:, 0], origins[:, 1] = front(p[:, 0], p[:, 1], h, self.car_length)
        steps = self._steps + 1
        terminated = code != NO_CRASH
        truncated = ~terminated & (steps >= self.max_steps)
        done = terminated | truncated
        idx = np.flatnonzero(done) if autoreset and done.any() else ()
        if self._movers is None:
            distances, movers, restart = self._sense(origins, h), None, None
        else:
            distances, movers, restart = self._sense_and_restart(origins, h, idx)
        rewards = np.where(terminated, REWARD_CRASH, reward)
        self._remember(distances)
        final_obs = self._obs(distances)
        info = {"final_obs": final_obs, "distances": distances, "collision": code,
                "poses": p.copy(), "steps": steps, "town": self._town.copy()}
        if movers is not None:
            info["movers"] = movers
        obs = final_obs
        if len(idx):
            obs = final_obs.copy()
            steps = steps.copy()
            p[idx], d_new = self._start(idx) if restart is None else restart
            steps[idx] = 0
            if self._history is not None:
                self._history[idx] = d_new[:, None, :]
            obs[idx] = self._obs(d_new, idx)
            distances = distances.copy()
            distances[idx] = d_new
        else:
            self._done = done
        self._steps, self._distances = steps, distances
        return obs, rewards, terminated, truncated, info

    def _sense_and_restart(self, origins, headings, idx):
        """The step's sensing in traffic, with the restart of cars ``idx`` (ended).

        Returns the step's readings (as :meth:`_sense`), the movers' poses they saw (N, M, 3)
        and the restarts' ``(poses, readings)`` (as :meth:`_start`, None without restarts).
        The ended cars' movers are drawn anew before their rays are cast, so that one cast
        serves both: the step's rays meet the movers as they were, the restarted cars' the new
        ones. The generator's draws come in the order of :meth:`_sense` then :meth:`_start`.
        """
        mv, offsets = self._movers, self._ray_offsets
        if len(idx) == 0:
            return self._sense(origins, headings), mv.poses(), None
        fan = self.scene.cast_fan(origins, headings, offsets)
        noise = self._noise((len(origins), self.n_sensors))
        seen = mv.x.copy(), mv.y.copy(), mv.h.copy()
        start, new_origins = self._start_in_traffic(idx)
        poses = self.towns.starts[start]
        both = tuple(np.concatenate([old, now[idx]]) for old, now in zip(seen, (mv.x, mv.y, mv.h)))
        moving = mv.cast(np.concatenate([origins, new_origins]), np.concatenate([headings, poses[:, 2]]),
                         offsets, self.max_range, poses=both)
        n = len(origins)
        d = self._with_noise(self._per_sensor(np.minimum(fan, moving[:n])), noise)
        restart = poses, self._add_noise(self._start_readings(start, moving[n:]))
        return d, mv.poses(*seen), restart

    # -- the observation -------------------------------------------------------------------
    def _start_history(self):
        """With obs_history k > 1, a history of k copies of the current readings (an episode's start)."""
        if self.obs_history > 1:
            self._history = np.repeat(self._distances[:, None, :], self.obs_history, axis=1)

    def _remember(self, distances):
        """Push the readings (N, n_sensors) onto the history (obs_history > 1; else nothing)."""
        if self._history is not None:
            self._history = np.concatenate([distances[:, None, :], self._history[:, :-1]], axis=1)

    def _obs(self, distances, rows=None):
        """Observations (k, obs_dim) float32 of the readings ``distances`` (k, n_sensors) of cars
        ``rows`` (default all): with obs_history > 1, of their stacked history (newest first)."""
        if self._history is not None:
            h = self._history if rows is None else self._history[rows]
            distances = h.reshape(len(h), -1)
        return np.divide(distances, self.max_range, dtype=np.float32)



def action_arcs_of(engine, actions, check=True):
    """The step tables of :meth:`Engine.advance` for (N,) actions (checked unless ``check`` is False)."""
    a = check_actions(actions, engine._n) if check else actions
    if len(a) == 1:
        return engine._one_arcs[a[0]]
    chord, half_turn, turn, pieces, reward = engine._action_arcs
    return chord[a], half_turn[a], turn[a], pieces[a], reward[a]


__all__ = ["Engine", "COLLISION_NAMES"]
