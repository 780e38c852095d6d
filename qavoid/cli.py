"""The ``qavoid`` command line: train, eval, render, play, watch, reproduce and docs.

::

    qavoid train --agent mlpq --sensors 7 --iterations 100000 --out car.npz
    qavoid eval car.npz                       # Table 2's counts on the test layout
    qavoid render car.npz --gif car.gif       # or --png-dir DIR, or --window
    qavoid play [--layout test] [--sensors 5] # drive it yourself with the arrow keys
    qavoid watch car.npz                      # the agent drives, its Q-values beside the town
    qavoid reproduce [--quick] [--jobs N]     # the paper's whole experiment
    qavoid reproduce --scheduler tcp://head:8786   # ... on a Dask cluster
    qavoid docs                               # where the tutorial's chapters are

Every failure the user can cause (a bad option, a missing or corrupt model file, a bad
setting) prints one line, ``qavoid COMMAND: error: ...``, to stderr and exits with status 2
(bad arguments) or 1 (anything else); never a traceback. An unexpected exception (a bug) is
also reported in one line; ``QAVOID_DEBUG=1`` shows its traceback.
"""
import argparse
import dataclasses
import os
import sys
import time

import numpy as np

EXIT_ERROR, EXIT_USAGE = 1, 2


class _Parser(argparse.ArgumentParser):
    """argparse, with its error printed as one line (no usage block)."""

    def error(self, message):
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


class _RandomPolicy:
    """Uniformly random actions: the baseline for ``render --policy random``."""

    def __init__(self, n_actions, seed=None):
        self.n_actions = n_actions
        self.rng = np.random.default_rng(seed)

    def act(self, obs, explore=False):
        return int(self.rng.integers(self.n_actions))


def _positive_int(text):
    try:
        value = int(text.replace("_", ""))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value


def _seed(text):
    try:
        value = int(text.replace("_", ""))
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a seed, an integer >= 0, got {text!r}")
    return value


def _check_output_file(path, option="--out"):
    """Refuse, before any work, an output path that cannot be written: a directory, a missing folder."""
    if os.path.isdir(path):
        raise ValueError(f"{option} {path!r} is a directory; give a file name such as {os.path.join(path, 'model.npz')!r}")
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise ValueError(f"{option} {path!r}: the directory {folder!r} does not exist (create it first)")
    if not os.access(folder, os.W_OK):
        raise ValueError(f"{option} {path!r}: the directory {folder!r} is not writable")


def _check_display(what):
    """Refuse, before any work, a window where none can be seen: no X11 or Wayland, a display that
    does not answer (SDL would fall back to drawing off-screen), or SDL_VIDEODRIVER=dummy."""
    from qavoid.render import check_display

    try:
        check_display(screen=True)
    except RuntimeError as exc:
        raise ValueError(f"{what} needs a display: {exc}") from None


def _int_list(text):
    try:
        values = tuple(int(v.replace("_", "")) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers such as 3,5,7, got {text!r}") from None
    return values


# MLPQConfig fields that `train` sets through its own options (or never: the seed is --seed)
_MLPQ_SET_ELSEWHERE = ("hidden", "batch_size", "buffer_size", "seed")


def _mlpq_option_names():
    from qavoid.mlpq import MLPQConfig

    return [f.name for f in dataclasses.fields(MLPQConfig) if f.name not in _MLPQ_SET_ELSEWHERE]


def _train_default(field):
    """The value ``train`` gives an MLPQConfig field it is not told: the paper grid's (MLPQConfig's, on
    the World's reward scale: rewards (-500 a crash) times WORLD_REWARD_SCALE, not MLPQConfig's own 1.0)."""
    from qavoid.mlpq import WORLD_REWARD_SCALE

    return WORLD_REWARD_SCALE if field.name == "reward_scale" else field.default


def _parse_bool(text):
    if text.lower() in ("1", "true", "yes", "on"):
        return True
    if text.lower() in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")


def _parse_like(default):
    """An argparse type that parses text into the type of ``default`` (bool, int, float or str)."""
    if isinstance(default, bool):
        return _parse_bool
    if isinstance(default, int):
        return lambda text: int(text.replace("_", ""))
    if isinstance(default, float):
        return float
    return str


def _rewards():
    from qavoid.world import REWARDS

    return list(REWARDS)


def _layouts():
    from qavoid.layouts import LAYOUT_NAMES

    return list(LAYOUT_NAMES)


def _world_options(args):
    """The ``--world-option NAME=VALUE`` settings as World keywords (none given: {})."""
    from qavoid.reproduce import parse_world_options

    return dict(parse_world_options(getattr(args, "world_options", None) or ()))


def _add_world_option(p):
    p.add_argument("--world-option", dest="world_options", action="append", default=None,
                   metavar="NAME=VALUE",
                   help="a World option, e.g. traffic=10, pedestrians=10 or obs_history=2 (a model "
                        "trained with obs_history=k needs the same k); repeat for several")


def _model_sensors(agent, args):
    """The sensors of a loaded model for the World of a command, given its --world-option obs_history."""
    from qavoid.models import model_sensors
    from qavoid.world import SENSOR_PRESETS_DEG

    history = _world_options(args).get("obs_history", 1)
    sensors = model_sensors(agent, history)
    if sensors not in SENSOR_PRESETS_DEG:
        stacked = [f"obs_history={sensors // n} with {n} sensors" for n in sorted(SENSOR_PRESETS_DEG)
                   if sensors % n == 0 and sensors > n]
        raise ValueError(f"the model takes {sensors * history} inputs, which is not 3, 5 or 7 sensors with "
                         f"obs_history={history}" + (f"; it was trained with {' or '.join(stacked)}: pass "
                                                     f"--world-option obs_history=K" if stacked else ""))
    return sensors


# ---- commands -------------------------------------------------------------------------------

def cmd_train(args):
    from qavoid.reproduce import RunSpec, make_agent
    from qavoid.training import train
    from qavoid.world import World

    _check_output_file(args.out)
    world = World(layout=args.layout, sensors=args.sensors, seed=args.seed, reward=args.reward,
                  **_world_options(args))
    spec = RunSpec(agent=args.agent, sensors=args.sensors, seed=args.seed, iterations=args.iterations,
                   hidden=tuple(args.hidden), batch_size=args.batch_size, buffer_size=args.buffer_size)
    overrides = {name: getattr(args, name) for name in _mlpq_option_names() if getattr(args, name) is not None}
    if overrides and args.agent != "mlpq":
        raise ValueError(f"options {sorted('--' + n.replace('_', '-') for n in overrides)} set MLPQ "
                         f"hyperparameters and need --agent mlpq, got --agent {args.agent}")
    agent = make_agent(spec, world, **overrides)
    check = World(layout="test", sensors=args.sensors, seed=1, reward=args.reward, **_world_options(args))
    every = max(args.iterations // 20, 1)
    started = time.perf_counter()
    history = train(agent, world, args.iterations, seed=args.seed, progress=None if args.progress else False,
                    curve_every=every, curve_world=check, curve_steps=min(1_000, every))
    from qavoid.training import duration_text

    elapsed = time.perf_counter() - started
    agent.save(args.out)
    crashes = int(history.crashes.sum())
    print(f"trained {args.agent} ({args.sensors} sensors, layout {args.layout}, reward {args.reward}, "
          f"seed {args.seed}) for {args.iterations:,} iterations in {duration_text(elapsed)}: "
          f"{len(history.episode_return)} episodes, {crashes} training crashes; saved {args.out}")
    net, reversing = history.curve_net_km_per_1000[-1], history.curve_reverse_share[-1]
    print(f"greedy check on the test town ({len(history.curve_iteration)} checks of "
          f"{min(1_000, every)} steps, the last at {int(history.curve_iteration[-1]):,}): "
          f"{history.curve_crashes_per_km[-1]:.2f} crashes/km, net {net:.2f} km "
          f"per 1,000 steps, reversing {100 * reversing:.0f}%, "
          f"{int(history.curve_cells_visited[-1])} cells (score it in full with 'qavoid eval {args.out}')")
    if not _drives(net, reversing):
        print(_why_not_driving(args.reward, net, reversing))
    return 0


#: a greedy check "drives" above this net km per 1,000 steps (a car that never stops makes 1.0)
#: and below this reverse share (rocking on the spot is 0.5)
DRIVING_NET_KM_PER_1000, DRIVING_REVERSE_SHARE = 0.3, 0.3


def _drives(net_km_per_1000, reverse_share):
    return net_km_per_1000 >= DRIVING_NET_KM_PER_1000 and reverse_share <= DRIVING_REVERSE_SHARE


def _why_not_driving(reward, net_km_per_1000, reverse_share):
    """The one line ``train`` ends with when its last greedy check did not drive: why, and what to add."""
    did = f"the car does not drive yet ({net_km_per_1000:.2f} km net per 1,000 steps, reversing {100 * reverse_share:.0f}%)"
    if reward == "paper":
        return (f"note: {did}: the paper's reward pays +5 for every crash-free step, backwards too, so rocking "
                "on the spot earns as much as driving; add --reward progress to train a driver (chapter 07)")
    return (f"note: {did}: train longer (--iterations), or see chapter 07 for the settings that drove "
            "(--agent mlpq --sensors 7 --iterations 100000)")


def cmd_evaluate(args):
    from qavoid.evaluation import evaluate
    from qavoid.models import load_agent
    from qavoid.world import World

    agent = load_agent(args.model)
    sensors = _model_sensors(agent, args)
    if args.suite is not None:
        return _evaluate_suite(agent, sensors, args)
    world = World(layout=args.layout, sensors=sensors, seed=args.seed, reward=args.reward,
                  **_world_options(args))
    report = evaluate(agent, world, steps=args.steps)
    print(f"{args.model}: {agent.kind}, {sensors} sensors, layout {args.layout}, seed {args.seed}")
    print(report)
    return 0


def _evaluate_suite(agent, sensors, args):
    """``qavoid eval MODEL --suite heldout``: every town of the suite, a line each as it is scored."""
    from qavoid.evaluation import evaluate_suite

    print(f"{args.model}: {agent.kind}, {sensors} sensors, suite {args.suite} "
          f"(the test town and random towns 1000-1019, never trained on), seed {args.seed}, "
          f"{args.steps:,} steps a town", flush=True)
    print(evaluate_suite(agent, args.suite, sensors=sensors, steps=args.steps, seed=args.seed,
                         progress=args.progress, reward=args.reward, **_world_options(args)))
    return 0


def cmd_render(args):
    from qavoid.figures import GIF_PX_PER_M, GIF_VIEW_M, agent_frames, drive_with_hud
    from qavoid.io import atomic_path
    from qavoid.models import check_fits, load_agent
    from qavoid.render import Hud, save_gif, save_png
    from qavoid.world import Action, World

    if (args.model is None) == (args.policy is None):
        raise ValueError("render needs a model file or --policy random (exactly one of them)")
    if not (args.gif or args.png_dir or args.window):
        raise ValueError("render needs at least one output: --gif PATH, --png-dir DIR or --window")
    if args.title and not args.hud:
        raise ValueError(f"--title {args.title!r} is written on the HUD, which --no-hud turns off")
    if args.window:
        _check_display("--window")
    if args.gif:
        _check_output_file(args.gif, "--gif")
        if os.path.splitext(args.gif)[1].lower() != ".gif":
            raise ValueError(f"--gif {args.gif!r} must end in .gif, got {os.path.splitext(args.gif)[1] or 'no extension'!r}")
    if args.png_dir:
        if os.path.exists(args.png_dir) and not os.path.isdir(args.png_dir):
            raise ValueError(f"--png-dir {args.png_dir!r} is a file; give a directory to write the frames into")
        os.makedirs(args.png_dir, exist_ok=True)
    if args.model is not None:
        agent = load_agent(args.model)
        sensors = _model_sensors(agent, args)
    else:
        sensors = args.sensors
        agent = _RandomPolicy(len(Action), seed=args.seed)
    if args.window:
        camera = dict(view_m=GIF_VIEW_M, px_per_m=GIF_PX_PER_M) if args.follow else {}
        world = World(layout=args.layout, sensors=sensors, seed=args.seed, render_mode="human", reward=args.reward,
                      **camera, **_world_options(args))
        hud = Hud(title=args.title) if args.hud else None
        try:
            check_fits(agent, world)
            for _ in drive_with_hud(agent, world, args.steps, hud):
                world.render(hud=hud)
        finally:
            world.close()
    if args.gif or args.png_dir:
        if args.model is None:
            agent = _RandomPolicy(len(Action), seed=args.seed)  # the window's drive used the first one's draws
        frames = agent_frames(agent, layout=args.layout, sensors=sensors, seed=args.seed, steps=args.steps,
                              title=args.title, hud=args.hud, follow=args.follow, reward=args.reward,
                              **_world_options(args))
        if args.gif:
            with atomic_path(args.gif) as tmp:  # the old file or the whole new one, also when killed
                save_gif(frames, tmp, fps=args.fps)
            print(f"wrote {args.gif} ({len(frames)} frames, every step, {args.fps} frames/s)")
        if args.png_dir:
            for i, frame in enumerate(frames):  # each PNG whole; other files in the folder are left alone
                with atomic_path(os.path.join(args.png_dir, f"frame_{i:04d}.png")) as tmp:
                    save_png(frame, tmp)
            print(f"wrote {len(frames)} PNG frames to {args.png_dir}")
    return 0


def _window_world(args, command, sensors):
    """The World of ``play`` or ``watch``, after refusing a missing display or a bad --record path."""
    from qavoid.world import World

    if args.record:  # the arguments first, then the machine: a typo is named wherever it runs
        from qavoid.play import check_record_path

        check_record_path(args.record, "--record")  # the extension too: before the window, not at Esc
    _check_display(command)
    return World(layout=args.layout, sensors=sensors, seed=args.seed, reward=args.reward, **_world_options(args))


def cmd_play(args):
    from qavoid.play import play

    world = _window_world(args, "play", args.sensors)
    print(f"qavoid play: {play(world, seed=args.seed, record=args.record)}")
    return 0


def cmd_watch(args):
    from qavoid.models import check_fits, load_agent
    from qavoid.play import watch

    if args.record:
        from qavoid.play import check_record_path

        check_record_path(args.record, "--record")
    _check_display("watch")  # before reading the model: the cheaper refusal first
    agent = load_agent(args.model)
    world = _window_world(args, "watch", _model_sensors(agent, args))
    check_fits(agent, world)
    print(f"qavoid watch: {watch(agent, world, seed=args.seed, record=args.record, speed=args.speed)}")
    return 0


def _print_runs(stats, out):
    """The line counting a grid's runs: trained, skipped because cached in ``out/runs``, failed."""
    print(f"{stats['total']} runs: {stats['cached']} skipped (cached in {os.path.join(out, 'runs')}), "
          f"{stats['trained']} trained, {len(stats['failed'])} failed")


def _print_checks(config, targets, drive):
    """reproduce's summary: what was compared, a PASS or FAIL line per check, and how to read them."""
    from qavoid.report import what_checks_mean

    seeds = f"mean over {config.seeds} seed{'s' if config.seeds > 1 else ''}"
    for title, checks in ((f"Checks against the paper's Table 2 ({seeds}):", targets),
                          ("Does the learned car drive? (the drive study, progress reward)", drive)):
        if checks:
            print(title)
            for text, ok in checks:
                print(f"  {'PASS' if ok else 'FAIL'}  {text}")
    if targets or drive:
        print(what_checks_mean(config))


def cmd_reproduce(args):
    from qavoid.reproduce import ReproduceConfig, log_stderr, reproduce

    overrides = {f.name: getattr(args, f.name) for f in dataclasses.fields(ReproduceConfig)
                 if getattr(args, f.name, None) is not None}
    if args.traffic_study:
        return _traffic_study(args, overrides)
    if args.generalization_study:
        return _generalization_study(args, overrides)
    config = ReproduceConfig.quick(**overrides) if args.quick else ReproduceConfig(**overrides)
    result = reproduce(config, args.out, jobs=args.jobs, log=log_stderr, scheduler=args.scheduler)
    stats = result["stats"]
    _print_runs(stats, args.out)
    _print_checks(config, result["targets"], result["drive_checks"])
    print(f"report: {result['paths']['report']}")
    return EXIT_ERROR if stats["failed"] else 0


# the grid's options that mean the same in the traffic study, by the study's field name
_STUDY_FROM_GRID = {"iterations": "iterations", "seeds": "seeds", "eval_steps": "eval_steps",
                    "eval_seed": "eval_seed", "train_layout": "train_layout", "test_layout": "test_layout",
                    "gif_steps": "gif_steps", "world_options": "world_options", "hidden": "hidden",
                    "batch_size": "table2_batch_size", "buffer_size": "table2_buffer_size"}


def _traffic_study(args, overrides):
    from qavoid.reproduce import log_stderr
    from qavoid.traffic_study import TrafficStudyConfig, traffic_study

    study = {name: overrides[grid] for name, grid in _STUDY_FROM_GRID.items() if grid in overrides}
    if "sensors" in overrides:
        if len(overrides["sensors"]) != 1:
            raise ValueError(f"--traffic-study takes one --sensors count, got {list(overrides['sensors'])}")
        study["sensors"] = overrides["sensors"][0]
    if args.traffic_cars is not None:
        study["traffic"] = args.traffic_cars
    config = TrafficStudyConfig.quick(**study) if args.quick else TrafficStudyConfig(**study)
    result = traffic_study(config, args.out, jobs=args.jobs, log=log_stderr, scheduler=args.scheduler)
    stats = result["stats"]
    _print_runs(stats, args.out)
    print(f"report: {result['paths']['report']}")
    return EXIT_ERROR if stats["failed"] else 0


def _generalization_study(args, overrides):
    from qavoid.generalization import GeneralizationConfig, generalization_study
    from qavoid.reproduce import log_stderr

    taken = sorted(set(overrides) - {"iterations", "seeds", "eval_steps", "eval_seed"})
    if taken or args.scheduler is not None or args.traffic_study:
        raise ValueError(f"--generalization-study takes --iterations, --seeds, --eval-steps, --eval-seed, --jobs "
                         f"and --quick, got {['--' + t.replace('_', '-') for t in taken] or '--scheduler/--traffic-study'}")
    config = GeneralizationConfig.quick(**overrides) if args.quick else GeneralizationConfig(**overrides)
    paths = generalization_study(config, args.out, jobs=args.jobs, log=log_stderr)
    print(f"report: {paths['report']}")
    print(f"the recipe, seed by seed: {paths['recipe']}")
    return 0


# ---- the parser -----------------------------------------------------------------------------

def docs_folder():
    """The folder of the tutorial's chapters: a clone's ``docs/``, else the copy a wheel installs
    in ``<prefix>/share/qavoid/docs``; None when neither is there."""
    import site
    import sysconfig

    import qavoid

    clone = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(qavoid.__file__))), "docs")
    prefixes = [sys.prefix, sysconfig.get_path("data"), getattr(site, "USER_BASE", None) or ""]
    for folder in [clone] + [os.path.join(p, "share", "qavoid", "docs") for p in prefixes if p]:
        if os.path.isfile(os.path.join(folder, "00-install.md")):
            return folder
    return None


def cmd_docs(args):
    folder = docs_folder()
    if folder is None:
        raise RuntimeError("the tutorial's chapters are not installed here: they come with the wheel "
                           "(<prefix>/share/qavoid/docs) and in a clone's docs/ folder")
    chapters = sorted(n for n in os.listdir(folder) if n[:2].isdigit() and n.endswith(".md"))
    print(f"The tutorial's chapters are in {folder}:")
    for name in chapters:
        with open(os.path.join(folder, name), encoding="utf-8") as f:
            title = f.readline().lstrip("# ").strip()
        print(f"  {name:<32} {title}")
    print("Read a chapter's .md, or open its notebook (.ipynb, pip install \"qavoid[docs]\"), from that folder: "
          "the exercise cells import their checks from it (checks/), and solutions/ has the answers.")
    return 0


def build_parser():
    """The argparse parser of every subcommand (the ``reproduce`` options come from ReproduceConfig)."""
    from qavoid.figures import GIF_PX_PER_M, GIF_VIEW_M
    from qavoid.reproduce import ReproduceConfig

    parser = _Parser(prog="qavoid", description="Obstacle avoidance with Q-learning (Arvinda & Senthilnath 2018), "
                                                "rebuilt in numpy.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    layouts = _layouts()

    p = sub.add_parser("train", help="train an agent and save it (.npz)",
                       description="Train a Q-table or MLP agent on a World and save the model.")
    p.add_argument("--agent", choices=("qtable", "mlpq"), default="mlpq", help="agent kind (default: mlpq)")
    p.add_argument("--sensors", type=int, choices=(3, 5, 7), default=7, help="number of sensors (default: 7)")
    p.add_argument("--layout", choices=layouts, default="train", help="layout to train on (default: train)")
    p.add_argument("--iterations", type=_positive_int, default=100_000,
                   help="training iterations, one car transition each (default: 100000, Table 1)")
    p.add_argument("--seed", type=_seed, default=0, help="seed of the World and the agent (default: 0)")
    p.add_argument("--hidden", type=_int_list, default=(256,), help="MLP hidden widths, e.g. 256 or 128,128 (default: 256)")
    p.add_argument("--batch-size", type=_positive_int, default=100, help="MLP minibatch size (default: 100)")
    p.add_argument("--buffer-size", type=_positive_int, default=50_000, help="MLP replay buffer size (default: 50000)")
    group = p.add_argument_group("MLP hyperparameters (MLPQConfig fields; default: the agent's own default)")
    from qavoid.mlpq import MLPQConfig

    for f in dataclasses.fields(MLPQConfig):
        if f.name in _MLPQ_SET_ELSEWHERE:
            continue
        group.add_argument(f"--{f.name.replace('_', '-')}", dest=f.name, type=_parse_like(f.default), default=None,
                           metavar=type(f.default).__name__.upper(),
                           help=f"{f.metadata.get('help', '')} (default: {_train_default(f)})")
    p.add_argument("--reward", choices=_rewards(), default="paper",
                   help="the World's reward: 'paper' (+5 a crash-free step) or 'progress' (pays for driving on; "
                        "chapter 07) (default: paper)")
    p.add_argument("--no-progress", dest="progress", action="store_false", help="do not print progress lines")
    p.add_argument("--out", required=True, help="model file to write (.npz)")
    _add_world_option(p)
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("eval", help="evaluate a saved model as the paper does (Table 2)",
                       description="Drive a saved model's greedy policy and print TP/FP/FN, precision, recall, "
                                   "F1 and driving metrics. The sensors come from the model.")
    p.add_argument("model", help="model file written by 'qavoid train' (or a reproduce run)")
    p.add_argument("--layout", choices=layouts, default="test", help="layout to drive (default: test)")
    p.add_argument("--steps", type=_positive_int, default=17_492, help="steps to score (default: 17492, Table 2)")
    p.add_argument("--seed", type=_seed, default=1, help="seed of the test World (default: 1)")
    p.add_argument("--reward", choices=_rewards(), default="paper",
                   help="the World's reward (does not change the scores, which count crashes and distance)")
    p.add_argument("--suite", choices=["heldout"], default=None,
                   help="score every town of a suite instead of --layout: 'heldout' is the test town and the "
                        "random towns of layout seeds 1000-1019, which nothing in the library trains on")
    p.add_argument("--no-progress", dest="progress", action="store_false",
                   help="with --suite, do not print a line as each town is scored")
    _add_world_option(p)
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("render", help="draw a policy driving: GIF, PNG frames or a window",
                       description="Drive a saved model (or a random policy) and write a GIF, PNG frames, "
                                   "or show a window.")
    p.add_argument("model", nargs="?", help="model file (or use --policy random)")
    p.add_argument("--policy", choices=("random",), help="drive a random policy instead of a model")
    p.add_argument("--sensors", type=int, choices=(3, 5, 7), default=7, help="sensors for --policy random (default: 7)")
    p.add_argument("--layout", choices=layouts, default="test", help="layout to drive (default: test)")
    p.add_argument("--steps", type=_positive_int, default=200, help="steps to drive (default: 200)")
    p.add_argument("--seed", type=_seed, default=1, help="seed of the World (default: 1)")
    p.add_argument("--gif", help="write an animated GIF here")
    p.add_argument("--fps", type=_positive_int, default=10, help="GIF frames per second (default: 10)")
    p.add_argument("--png-dir", help="write every frame as a PNG into this directory")
    p.add_argument("--window", action="store_true", help="show a pygame window")
    p.add_argument("--reward", choices=_rewards(), default="paper",
                   help="the World's reward, shown on the HUD (default: paper)")
    p.add_argument("--hud", action=argparse.BooleanOptionalAction, default=True,
                   help="write step, action, reward, return, crashes and readings on each frame (default: on)")
    p.add_argument("--follow", action=argparse.BooleanOptionalAction, default=True,
                   help=f"a camera following the car ({GIF_VIEW_M:g} m at {GIF_PX_PER_M:g} px/m), or with "
                        "--no-follow the whole town (default: follow)")
    p.add_argument("--title", default="", help="a caption on the HUD's first line (default: none)")
    _add_world_option(p)
    p.set_defaults(func=cmd_render)

    p = sub.add_parser("docs", help="say where the tutorial's chapters are (they come with the package)",
                       description="Print the folder of the tutorial's chapters and their titles.")
    p.set_defaults(func=cmd_docs)

    p = sub.add_parser("play", help="drive the car yourself in a window (arrow keys)",
                       description="Drive the car with the arrow keys: Up FORWARD, Down REVERSE, Left LEFT, "
                                   "Right RIGHT. A press is one step, a held key one step every 0.1 s; with no "
                                   "key held the World waits. R restarts, Esc quits.")
    p.add_argument("--layout", choices=layouts, default="test", help="layout to drive (default: test)")
    p.add_argument("--sensors", type=int, choices=(3, 5, 7), default=7, help="number of sensors (default: 7)")
    p.add_argument("--seed", type=_seed, default=None, help="seed of the World's start positions (default: random)")
    p.add_argument("--reward", choices=_rewards(), default="paper",
                   help="the World's reward, shown on the HUD (default: paper)")
    p.add_argument("--record", metavar="GIF", help="write every step's frame to this GIF (10 frames/s)")
    _add_world_option(p)
    p.set_defaults(func=cmd_play)

    from qavoid.play import SPEEDS, WATCH_SPEED

    p = sub.add_parser("watch", help="watch a saved model drive, its Q-values beside the town",
                       description="A window with the model's greedy policy driving and its Q-values for the "
                                   "four actions, the chosen one highlighted. Space pauses, N (or Right) "
                                   "steps while paused, + and - change the speed, R restarts, Esc quits.")
    p.add_argument("model", help="model file written by 'qavoid train' (or a reproduce run)")
    p.add_argument("--layout", choices=layouts, default="test", help="layout to drive (default: test)")
    p.add_argument("--seed", type=_seed, default=1, help="seed of the World (default: 1)")
    p.add_argument("--reward", choices=_rewards(), default="paper",
                   help="the World's reward, shown on the HUD: the one the model was trained with (default: paper)")
    p.add_argument("--speed", type=int, choices=SPEEDS, default=WATCH_SPEED,
                   help=f"steps per second to start with (default: {WATCH_SPEED})")
    p.add_argument("--record", metavar="GIF", help="write every step's frame to this GIF (10 frames/s)")
    _add_world_option(p)
    p.set_defaults(func=cmd_watch)

    p = sub.add_parser("reproduce", help="run the paper's experiment grid and write the report",
                       description="Train and evaluate Table 1's grid in worker processes (cached), and write "
                                   "report.md, fig4.png, a GIF, PNG frames and results.json.")
    p.add_argument("--quick", action="store_true", help="a small grid that runs in under a minute")
    p.add_argument("--jobs", type=_positive_int, default=None, help="worker processes (default: all cores)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS|local:N",
                   help="train on a Dask cluster instead: a dask.distributed scheduler's address "
                        "(tcp://HOST:8786) or local:N for N local workers; needs the 'cluster' extra")
    p.add_argument("--out", default="qavoid-results", help="output directory (default: ./qavoid-results)")
    p.add_argument("--traffic-study", action="store_true",
                   help="run the traffic study instead (qavoid.traffic_study: both agents, one sensor count, "
                        "other cars 0/5/10/20 with as many pedestrians, obs_history 1 and 2, rewards "
                        "progress and paper); --sensors takes one count, --table2-batch-size and "
                        "--table2-buffer-size set the MLP's")
    p.add_argument("--generalization-study", action="store_true",
                   help="run the generalization study instead (qavoid.generalization: MLPQ-7 and QTable-5 "
                        "trained on 1, 4, 16 and 64 random towns, scored on them and on the held-out suite; "
                        "about an hour on 2 cores)")
    p.add_argument("--traffic-cars", type=_int_list, default=None,
                   help="with --traffic-study: the numbers of other cars (default: 0,5,10,20)")
    for f in dataclasses.fields(ReproduceConfig):
        if f.name == "world_options":
            p.add_argument("--world-option", dest="world_options", action="append", default=None,
                           metavar="NAME=VALUE", help=f"{f.metadata['help']}; repeat for several")
            continue
        if f.name in ("reward", "train_layout", "test_layout"):
            p.add_argument(f"--{f.name.replace('_', '-')}", dest=f.name, default=None,
                           choices=_rewards() if f.name == "reward" else layouts,
                           help=f"{f.metadata['help']} (default: {f.default})")
            continue
        if isinstance(f.default, bool):
            kind = _parse_bool
        elif f.name == "curve_points":
            kind = int
        elif isinstance(f.default, tuple):
            kind = _int_list
        elif isinstance(f.default, int):
            kind = _seed if "seed" in f.name else _positive_int
        else:
            kind = str
        p.add_argument(f"--{f.name.replace('_', '-')}", dest=f.name, type=kind, default=None,
                       help=f"{f.metadata['help']} (default: {_show(f.default)})")
    p.set_defaults(func=cmd_reproduce)
    return parser


def _show(value):
    return ",".join(str(v) for v in value) if isinstance(value, tuple) else str(value)


def main(argv=None):
    """Run the command line; returns the exit status (0 success, 1 error, 2 bad arguments)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, TypeError, OSError, RuntimeError, ImportError) as exc:
        message = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"qavoid {args.command}: error: {message}", file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt as exc:  # its text, if any, says what was saved (play/watch: the recording)
        print(f"qavoid {args.command}: interrupted" + (f"; {exc}" if str(exc) else ""), file=sys.stderr)
        return 130
    except Exception as exc:  # a bug, not a user error: still one line, traceback on request
        if os.environ.get("QAVOID_DEBUG"):
            raise
        print(f"qavoid {args.command}: internal error: {type(exc).__name__}: {exc} "
              "(set QAVOID_DEBUG=1 to see the traceback)", file=sys.stderr)
        return EXIT_ERROR


if __name__ == "__main__":
    sys.exit(main())
