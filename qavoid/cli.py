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

This module runs the commands; what they accept, and the checks of their arguments made
before any work, are :mod:`qavoid.cli_parser`'s.
"""
import dataclasses
import os
import sys
import time

import numpy as np

from qavoid import cli_parser
from qavoid.cli_parser import (EXIT_ERROR, EXIT_USAGE, check_output_file, check_window,  # noqa: F401
                               command_sensors, mlpq_option_names, world_options)


class _RandomPolicy:
    """Uniformly random actions: the baseline for ``render --policy random``."""

    def __init__(self, n_actions, seed=None):
        self.n_actions = n_actions
        self.rng = np.random.default_rng(seed)

    def act(self, obs, explore=False):
        return int(self.rng.integers(self.n_actions))


# ---- commands -------------------------------------------------------------------------------

def cmd_train(args):
    """``qavoid train``: train an agent on a World, save it, print a greedy check of its driving."""
    from qavoid.reproduce import RunSpec, make_agent
    from qavoid.training import train
    from qavoid.world import World

    check_output_file(args.out)
    world = World(layout=args.layout, sensors=args.sensors, seed=args.seed, reward=args.reward,
                  **world_options(args))
    spec = RunSpec(agent=args.agent, sensors=args.sensors, seed=args.seed, iterations=args.iterations,
                   hidden=tuple(args.hidden), batch_size=args.batch_size, buffer_size=args.buffer_size)
    overrides = {name: getattr(args, name) for name in mlpq_option_names() if getattr(args, name) is not None}
    if overrides and args.agent != "mlpq":
        raise ValueError(f"options {sorted('--' + n.replace('_', '-') for n in overrides)} set MLPQ "
                         f"hyperparameters and need --agent mlpq, got --agent {args.agent}")
    agent = make_agent(spec, world, **overrides)
    # the greedy checks drive the test town: options of the random layout (a pool) stay with training
    on_test = {k: v for k, v in world_options(args).items() if k not in ("towns", "layout_seed")}
    check = World(layout="test", sensors=args.sensors, seed=1, reward=args.reward, **on_test)
    every = max(args.iterations // 20, 1)
    started = time.perf_counter()
    history = train(agent, world, args.iterations, seed=args.seed, progress=args.progress,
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
    """``qavoid eval MODEL``: score a saved model's greedy policy as section 3.3 does (or a ``--suite``)."""
    from qavoid.evaluation import evaluate
    from qavoid.models import load_agent
    from qavoid.world import World

    agent = load_agent(args.model)
    sensors = command_sensors(agent, args)
    if args.suite is not None:
        return _evaluate_suite(agent, sensors, args)
    world = World(layout=args.layout, sensors=sensors, seed=args.seed, reward=args.reward,
                  **world_options(args))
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
                         progress=args.progress, reward=args.reward, **world_options(args)))
    return 0


def cmd_render(args):
    """``qavoid render``: drive a saved model or a random policy into a GIF, PNG frames or a window."""
    from qavoid.figures import GIF_PX_PER_M, GIF_VIEW_M, agent_frames, drive_with_hud
    from qavoid.atomic import atomic_path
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
        check_window("--window")
    if args.gif:
        check_output_file(args.gif, "--gif")
        if os.path.splitext(args.gif)[1].lower() != ".gif":
            raise ValueError(f"--gif {args.gif!r} must end in .gif, got {os.path.splitext(args.gif)[1] or 'no extension'!r}")
    if args.png_dir:
        if os.path.exists(args.png_dir) and not os.path.isdir(args.png_dir):
            raise ValueError(f"--png-dir {args.png_dir!r} is a file; give a directory to write the frames into")
        os.makedirs(args.png_dir, exist_ok=True)
    if args.model is not None:
        agent = load_agent(args.model)
        sensors = command_sensors(agent, args)
    else:
        sensors = args.sensors
        agent = _RandomPolicy(len(Action), seed=args.seed)
    if args.window:
        camera = dict(view_m=GIF_VIEW_M, px_per_m=GIF_PX_PER_M) if args.follow else {}
        world = World(layout=args.layout, sensors=sensors, seed=args.seed, render_mode="human", reward=args.reward,
                      **camera, **world_options(args))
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
                              **world_options(args))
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
    check_window(command)
    return World(layout=args.layout, sensors=sensors, seed=args.seed, reward=args.reward, **world_options(args))


def cmd_play(args):
    """``qavoid play``: drive the car yourself in a window, with the arrow keys."""
    from qavoid.play import play

    world = _window_world(args, "play", args.sensors)
    print(f"qavoid play: {play(world, seed=args.seed, record=args.record)}")
    return 0


def cmd_watch(args):
    """``qavoid watch MODEL``: a window with the model driving and its Q-values beside the town."""
    from qavoid.models import check_fits, load_agent
    from qavoid.play import watch

    if args.record:
        from qavoid.play import check_record_path

        check_record_path(args.record, "--record")
    check_window("watch")  # before reading the model: the cheaper refusal first
    agent = load_agent(args.model)
    world = _window_world(args, "watch", command_sensors(agent, args))
    check_fits(agent, world)
    print(f"qavoid watch: {watch(agent, world, seed=args.seed, record=args.record, speed=args.speed)}")
    return 0


def cmd_reproduce(args):
    """``qavoid reproduce``: the paper's grid, or a traffic or generalization study, and its report."""
    from qavoid.report import summary_lines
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
    print("\n".join(summary_lines(config, stats, args.out, result["targets"], result["drive_checks"])))
    return EXIT_ERROR if stats["failed"] else 0


# the grid's options that mean the same in the traffic study, by the study's field name
_STUDY_FROM_GRID = {"iterations": "iterations", "seeds": "seeds", "eval_steps": "eval_steps",
                    "eval_seed": "eval_seed", "train_layout": "train_layout", "test_layout": "test_layout",
                    "gif_steps": "gif_steps", "world_options": "world_options", "hidden": "hidden",
                    "batch_size": "table2_batch_size", "buffer_size": "table2_buffer_size"}


def _traffic_study(args, overrides):
    from qavoid.report import runs_line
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
    print(runs_line(stats, args.out))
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


# ---- docs ---------------------------------------------------------------------------------------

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
    """``qavoid docs``: print the folder of the tutorial's chapters and their titles."""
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
    """The argparse parser of every subcommand (:func:`qavoid.cli_parser.build_parser`), with each
    subcommand's command as its ``func``: ``args.func(args)`` runs it."""
    return cli_parser.build_parser(COMMANDS)


#: the function that runs each subcommand
COMMANDS = {"train": cmd_train, "eval": cmd_evaluate, "render": cmd_render, "docs": cmd_docs,
            "play": cmd_play, "watch": cmd_watch, "reproduce": cmd_reproduce}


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
