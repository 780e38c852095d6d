"""The ``qavoid`` command line's arguments: their types, one parser per subcommand, their checks.

:func:`build_parser` says what each subcommand accepts, and the checks here (an output file
that cannot be written, a window that cannot be seen, a model that does not fit the World's
options) refuse, before any work, what parses but cannot run; :mod:`qavoid.cli` says what
each command does.

A bad option is refused in one line, ``qavoid COMMAND: error: ...``, with exit status 2
(:data:`EXIT_USAGE`). The ``train`` options of the MLP come from the fields of
:class:`~qavoid.mlpq.MLPQConfig`, the ``reproduce`` options from those of
:class:`~qavoid.experiment.ReproduceConfig`.
"""
import argparse
import dataclasses
import os

EXIT_ERROR, EXIT_USAGE = 1, 2


class _Parser(argparse.ArgumentParser):
    """argparse, with its error printed as one line (no usage block)."""

    def error(self, message):
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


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


def _int_list(text):
    try:
        values = tuple(int(v.replace("_", "")) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers such as 3,5,7, got {text!r}") from None
    return values


# MLPQConfig fields that `train` sets through its own options (or never: the seed is --seed)
_MLPQ_SET_ELSEWHERE = ("hidden", "batch_size", "buffer_size", "seed")


def mlpq_option_names():
    """The MLPQConfig fields that ``train`` takes as options of their own (``--lr``, ``--gamma``, ...)."""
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


def _add_world_option(p):
    p.add_argument("--world-option", dest="world_options", action="append", default=None,
                   metavar="NAME=VALUE",
                   help="a World option, e.g. traffic=10, pedestrians=10 or obs_history=2 (a model "
                        "trained with obs_history=k needs the same k); repeat for several")


def _show(value):
    return ",".join(str(v) for v in value) if isinstance(value, tuple) else str(value)


# ---- checks of the parsed arguments, made before any work ------------------------------------

def check_output_file(path, option="--out"):
    """Refuse, before any work, an output path that cannot be written: a directory, a missing folder."""
    if os.path.isdir(path):
        raise ValueError(f"{option} {path!r} is a directory; give a file name such as {os.path.join(path, 'model.npz')!r}")
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise ValueError(f"{option} {path!r}: the directory {folder!r} does not exist (create it first)")
    if not os.access(folder, os.W_OK):
        raise ValueError(f"{option} {path!r}: the directory {folder!r} is not writable")


def check_window(what):
    """Refuse, before any work, a window where none can be seen: no X11 or Wayland, a display that
    does not answer (SDL would fall back to drawing off-screen), or SDL_VIDEODRIVER=dummy."""
    from qavoid.display import check_display

    try:
        check_display(screen=True)
    except RuntimeError as exc:
        raise ValueError(f"{what} needs a display: {exc}") from None


def world_options(args):
    """The ``--world-option NAME=VALUE`` settings as World keywords (none given: {})."""
    from qavoid.experiment import parse_world_options

    return dict(parse_world_options(getattr(args, "world_options", None) or ()))


def command_sensors(agent, args):
    """The sensors of a loaded model for the World of a command, given its --world-option obs_history."""
    from qavoid.models import model_sensors
    from qavoid.world import SENSOR_PRESETS_DEG

    history = world_options(args).get("obs_history", 1)
    sensors = model_sensors(agent, history)
    if sensors not in SENSOR_PRESETS_DEG:
        stacked = [f"obs_history={sensors // n} with {n} sensors" for n in sorted(SENSOR_PRESETS_DEG)
                   if sensors % n == 0 and sensors > n]
        raise ValueError(f"the model takes {sensors * history} inputs, which is not 3, 5 or 7 sensors with "
                         f"obs_history={history}" + (f"; it was trained with {' or '.join(stacked)}: pass "
                                                     f"--world-option obs_history=K" if stacked else ""))
    return sensors


# ---- the subcommands ------------------------------------------------------------------------

def _add_train(sub, layouts):
    from qavoid.mlpq import MLPQConfig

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
    for f in dataclasses.fields(MLPQConfig):
        if f.name in _MLPQ_SET_ELSEWHERE:
            continue
        group.add_argument(f"--{f.name.replace('_', '-')}", dest=f.name, type=_parse_like(f.default), default=None,
                           metavar=type(f.default).__name__.upper(),
                           help=f"{f.metadata.get('help', '')} (default: {_train_default(f)})")
    p.add_argument("--reward", choices=_rewards(), default="paper",
                   help="the World's reward: 'paper' (+5 a crash-free step) or 'progress' (pays for driving on; "
                        "chapter 07) (default: paper)")
    shown = p.add_mutually_exclusive_group()
    shown.add_argument("--progress", dest="progress", action="store_true", default=None,
                       help="print progress lines to stderr, every 2 s and at the end, however short the run "
                            "(default: on runs of 20,000 iterations or more)")
    shown.add_argument("--no-progress", dest="progress", action="store_false", default=None,
                       help="do not print progress lines")
    p.add_argument("--out", required=True, help="model file to write (.npz)")
    _add_world_option(p)
    return p


def _add_eval(sub, layouts):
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
    return p


def _add_render(sub, layouts):
    from qavoid.figures import GIF_PX_PER_M, GIF_VIEW_M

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
    return p


def _add_docs(sub, layouts):
    p = sub.add_parser("docs", help="say where the tutorial's chapters are (they come with the package)",
                       description="Print the folder of the tutorial's chapters and their titles.")
    return p


def _add_play(sub, layouts):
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
    return p


def _add_watch(sub, layouts):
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
    return p


def _add_reproduce(sub, layouts):
    from qavoid.experiment import ReproduceConfig

    p = sub.add_parser("reproduce", help="run the paper's experiment grid and write the report",
                       description="Train and evaluate Table 1's grid in worker processes (cached), and write "
                                   "report.md, fig4.png, drive_curves.png, a GIF, PNG frames and results.json.")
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
    return p


#: the subcommands in the order ``qavoid --help`` lists them
SUBCOMMANDS = (("train", _add_train), ("eval", _add_eval), ("render", _add_render), ("docs", _add_docs),
               ("play", _add_play), ("watch", _add_watch), ("reproduce", _add_reproduce))


def build_parser(commands=None):
    """The argparse parser of every subcommand (the ``reproduce`` options come from ReproduceConfig).

    ``commands``: ``{name: function}``, each set as its subcommand's ``func`` default (what
    :func:`qavoid.cli.build_parser` passes, so that ``args.func(args)`` runs the command);
    None: no ``func``.
    """
    parser = _Parser(prog="qavoid", description="Obstacle avoidance with Q-learning (Arvinda & Senthilnath 2018), "
                                                "rebuilt in numpy.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    layouts = _layouts()
    for name, add in SUBCOMMANDS:
        p = add(sub, layouts)
        if commands is not None:
            p.set_defaults(func=commands[name])
    return parser
