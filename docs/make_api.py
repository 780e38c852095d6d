"""Write docs/api.md, the API reference, from the docstrings of the real objects.

Nothing here is copied by hand: every signature comes from :func:`inspect.signature`, every
text from the object's docstring, every config field's description from its dataclass
metadata, every World option's default from ``qavoid.world.DEFAULT_OPTIONS``. Edit a
docstring, run this script, commit both.

    python docs/make_api.py            # rewrite docs/api.md
    python docs/make_api.py --check    # exit 1 if docs/api.md is not what this script writes

The test suite runs ``--check`` (tests/test_api_docs.py), so a docstring changed without
regenerating the page fails CI.
"""

import argparse
import dataclasses
import enum
import importlib
import inspect
import io
import pathlib
import pkgutil
import re
import sys
import tokenize

HERE = pathlib.Path(__file__).resolve().parent
API_MD = HERE / "api.md"

# (module, section title), in the page's order. The names documented in each module are its
# __all__ if it has one, else every public class and function defined in it, in source order: a
# new public function shows up here without editing this list. Any other module of the package
# with a public name not documented here is added after these by all_sections(), titled by its
# docstring's first line, so the page stays complete when a module is added.
SECTIONS = [
    ("qavoid.world", "The World"),
    ("qavoid.actions", "Actions and crash codes"),
    ("qavoid.rewards", "Rewards"),
    ("qavoid.options", "World options and sensors"),
    ("qavoid.kinematics", "The car's motion"),
    ("qavoid.towns", "Towns and pools of towns"),
    ("qavoid.geometry", "Ray casting and collision tests: the maths, all-pairs"),
    ("qavoid.scene", "The grid-indexed Scene: fast repeated ray casts and box collisions"),
    ("qavoid.grid", "The Scene's grid index"),
    ("qavoid.aimed", "The Scene's many-origin ray cast: aimed rays"),
    ("qavoid.boxes", "The Scene's box collisions"),
    ("qavoid.castchecks", "Argument checks of the ray casts"),
    ("qavoid.layouts", "The towns"),
    ("qavoid.roads", "The road network of the other cars"),
    ("qavoid.traffic", "Moving obstacles: other cars and pedestrians"),
    ("qavoid.traffic_sensing", "Sensing and collisions against the moving obstacles"),
    ("qavoid.traffic_study", "The traffic study"),
    ("qavoid.qtable", "Tabular Q-learning (Algorithm 1)"),
    ("qavoid.discretiser", "From sensor readings to Q-table states"),
    ("qavoid.mlp", "The multi-layer perceptron and its losses"),
    ("qavoid.optim", "Optimisers"),
    ("qavoid.replay", "Experience replay"),
    ("qavoid.mlpq", "Q-learning with an MLP (Algorithm 2)"),
    ("qavoid.mlpq_config", "MLPQ's hyperparameters and the driver recipe"),
    ("qavoid.training", "Training"),
    ("qavoid.history", "What training records: History and the loop's state"),
    ("qavoid.checkpoints", "Training checkpoints"),
    ("qavoid.learning_step", "The fast learning step"),
    ("qavoid.blas_threads", "One BLAS thread for small products"),
    ("qavoid.evaluation", "Evaluation (section 3.3)"),
    ("qavoid.suite", "Suites of towns: the held-out suite"),
    ("qavoid.generalization", "The generalization study"),
    ("qavoid.generalization_report", "The generalization study's report"),
    ("qavoid.policies", "Baseline policies"),
    ("qavoid.reproduce", "Reproducing the experiment grid"),
    ("qavoid.experiment", "The experiment grid's settings and runs"),
    ("qavoid.run_cache", "The grid's cache of finished runs"),
    ("qavoid.cluster", "The experiment grid on a Dask cluster"),
    ("qavoid.results", "The grid's results: summaries and checks against the paper"),
    ("qavoid.report", "The reproduction report"),
    ("qavoid.figures", "The reproduction's figures"),
    ("qavoid.render", "Rendering"),
    ("qavoid.display", "Finding a screen for a window"),
    ("qavoid.play", "Driving it yourself and watching an agent: the windows"),
    ("qavoid.io", "Saved models (.npz)"),
    ("qavoid.generator_state", "A random generator's state as flat rng.* entries"),
    ("qavoid.atomic", "Writing files safely: atomic files and folders, a lock"),
    ("qavoid.models", "Loading a saved model"),
    ("qavoid.checks", "Argument checks"),
    ("qavoid.gym", "Gymnasium registration"),
    ("qavoid.cli", "The command line"),
    ("qavoid.cli_parser", "The command line's arguments"),
    ("qavoid.pi", "Raspberry Pi"),
    ("qavoid.pi.sim", "Simulated Raspberry Pi hardware"),
]

# Modules of the engine behind World and BatchWorld: not an API of their own, left off the page.
# A class built on one of their classes (World, BatchWorld on the Engine) shows, of what it
# inherits from there, only the methods named in INHERITED_API.
INTERNAL_MODULES = {"qavoid.engine", "qavoid.views"}
INHERITED_API = ("front_distance_m", "state_dict", "load_state_dict", "close")

# The names a reader looks for first: the package's exports, then these, in this order.
EXTRA_PUBLIC = [("qavoid.suite", "evaluate_suite"), ("qavoid.suite", "SuiteReport")]

HEADER = """\
# API reference

<!-- Generated by docs/make_api.py from the docstrings. Do not edit by hand:
     change the docstring, then run `python docs/make_api.py`. -->

Every signature and text on this page is read from the code itself by
[`docs/make_api.py`](make_api.py); the test suite fails when the page is out of date. It
documents every public name of every module of the package (a module's `__all__`, or else its
public classes and functions), each once, under the module that defines or exports it; the
engine behind `World` and `BatchWorld` (`qavoid.engine`) is not an API and is left out.
"""


def _clean(text):
    """Drop memory addresses from reprs (``<object at 0x7f...>``) so that output is stable."""
    return re.sub(r" at 0x[0-9a-fA-F]+", "", text)


def _signature(obj):
    try:
        return _clean(str(inspect.signature(obj)))
    except (TypeError, ValueError):  # builtins and exception classes have none
        return None


def _doc_block(obj):
    """The object's docstring as a fenced text block (its tables and lists kept as written)."""
    doc = inspect.getdoc(obj)
    if not doc:
        return ["*(no docstring)*", ""]
    return ["```text", _clean(doc), "```", ""]


def _first_line(obj):
    doc = inspect.getdoc(obj) or ""
    return doc.strip().splitlines()[0] if doc.strip() else ""


def public_names(module):
    """Names documented for ``module``: ``__all__``, else its own public classes and functions."""
    names = getattr(module, "__all__", None)
    if names is not None:
        return list(names)
    own = []
    for name, obj in vars(module).items():
        if name.startswith("_") or not (inspect.isclass(obj) or inspect.isfunction(obj)):
            continue
        if getattr(obj, "__module__", None) != module.__name__:
            continue
        try:
            line = inspect.getsourcelines(obj)[1]
        except (OSError, TypeError):
            line = 10**9
        own.append((line, name))
    return [name for _, name in sorted(own)]


# the engine's mixins that live in a documented module (its plain state in qavoid.worldstate)
INTERNAL_CLASSES = {"qavoid.worldstate.EngineState"}


def _internal(cls):
    """Whether ``cls`` is defined in one of the INTERNAL_MODULES, or is one of INTERNAL_CLASSES."""
    module = getattr(cls, "__module__", None)
    return module in INTERNAL_MODULES or f"{module}.{getattr(cls, '__qualname__', '')}" in INTERNAL_CLASSES


def _own_and_private_bases(cls):
    """``cls``, the private classes it inherits from and its internal bases (see INTERNAL_MODULES)."""
    return [k for k in cls.__mro__ if k is cls or (k is not object and (k.__name__.startswith("_")
                                                                        or _internal(k)))]


def _members(cls):
    """Public methods and properties of ``cls`` and its private bases, in definition order; of an
    internal base, only those named in INHERITED_API. ``__call__`` is public (calling the
    object); every other name starting with ``_`` is left out."""
    out, seen = [], set()
    for name, raw in [(n, r) for k in _own_and_private_bases(cls) for n, r in vars(k).items()
                      if not _internal(k) or n in INHERITED_API]:
        if name in seen:
            continue
        seen.add(name)
        if name.startswith("_") and name != "__call__":
            continue
        if isinstance(raw, property):
            out.append((name, "property", raw))
        elif isinstance(raw, classmethod):
            out.append((name, "classmethod", raw.__func__))
        elif isinstance(raw, staticmethod):
            out.append((name, "staticmethod", raw.__func__))
        elif inspect.isfunction(raw):
            out.append((name, "method", raw))
    return out


def _method_signature(func, kind):
    sig = _signature(func)
    if sig is None:
        return "(...)"
    if kind in ("method", "classmethod"):  # hide self / cls
        sig = re.sub(r"^\((self|cls)(, )?", "(", sig)
    return sig


def _dataclass_table(cls):
    rows = ["| field | default | description |", "|---|---|---|"]
    for f in dataclasses.fields(cls):
        if f.default is not dataclasses.MISSING:
            default = f"`{_clean(repr(f.default))}`"
        elif f.default_factory is not dataclasses.MISSING:
            default = f"`{_clean(repr(f.default_factory()))}`"
        else:
            default = "required"
        desc = f.metadata.get("help", "") if f.metadata else ""
        rows.append(f"| `{f.name}` | {default} | {desc.replace('|', '/')} |")
    return rows + [""]


def _option_comments(module):
    """``{name: comment}`` for the ``"name": value,  # comment`` lines of DEFAULT_OPTIONS."""
    try:
        source = inspect.getsource(module)
    except OSError:
        return {}
    start = source.find("DEFAULT_OPTIONS = {")
    if start < 0:
        return {}
    end = source.find("\n}", start)
    comments = {}
    for line in source[start:end].splitlines()[1:]:
        key = re.match(r'\s*"(\w+)"\s*:', line)
        if key is None:
            continue
        toks = [t for t in tokenize.generate_tokens(io.StringIO(line.strip() + "\n").readline)
                if t.type == tokenize.COMMENT]
        comments[key.group(1)] = toks[0].string.lstrip("# ").strip() if toks else ""
    return comments


def _world_options(module):
    options = getattr(module, "DEFAULT_OPTIONS", None)
    if not options:
        return []
    comments = _option_comments(module)
    rows = ["#### World options (`**options`)", "",
            "The keyword options of `World` and `BatchWorld`, from `qavoid.world.DEFAULT_OPTIONS`:", "",
            "| option | default | meaning |", "|---|---|---|"]
    for name, value in options.items():
        rows.append(f"| `{name}` | `{value!r}` | {comments.get(name, '').replace('|', '/')} |")
    return rows + [""]


def document(qualname, obj, module):
    """Markdown lines for one public object."""
    lines = [f"### `{qualname}`", ""]
    if inspect.isclass(obj):
        if issubclass(obj, enum.Enum):
            lines += ["*enum*: " + ", ".join(f"`{m.name} = {m.value!r}`" for m in obj), ""]
            lines += _doc_block(obj)
            return lines
        sig = _signature(obj)
        bases = [b for b in obj.__bases__
                 if b is not object and not b.__name__.startswith("_") and not _internal(b)]
        kind = "exception" if issubclass(obj, BaseException) else "class"
        lines += [f"*{kind}* `{obj.__name__}{sig if sig is not None else ''}`", ""]
        if bases:
            lines += ["Bases: " + ", ".join(f"`{b.__module__}.{b.__qualname__}`" for b in bases), ""]
        lines += _doc_block(obj)
        if dataclasses.is_dataclass(obj):
            lines += _dataclass_table(obj)
        if obj.__name__ == "World":
            lines += _world_options(module)
        for name, kind, member in _members(obj):
            if kind == "property":
                lines += [f"#### `{obj.__name__}.{name}` *(property)*", ""]
            else:
                tag = f" *({kind})*" if kind != "method" else ""
                lines += [f"#### `{obj.__name__}.{name}{_method_signature(member, kind)}`{tag}", ""]
            lines += _doc_block(member)
        return lines
    if callable(obj):
        sig = _signature(obj)
        lines += [f"*function* `{getattr(obj, '__name__', qualname.split('.')[-1])}{sig or '(...)'}`", ""]
        lines += _doc_block(obj)
        return lines
    # a constant
    lines[0] = f"### `{qualname}` = `{_clean(repr(obj))}`"
    return lines


def package_modules():
    """Names of every importable module of qavoid, sorted (``__main__`` modules and the
    ``qavoid.examples`` scripts, which run, left out)."""
    import qavoid

    return sorted(info.name for info in pkgutil.walk_packages(qavoid.__path__, "qavoid.")
                  if "__main__" not in info.name.split(".")
                  and info.name.split(".")[1:2] != ["examples"]  # scripts to run, not an API
                  and info.name not in INTERNAL_MODULES)


def all_sections():
    """SECTIONS, then every other module that has a public name no section documents yet."""
    sections = list(SECTIONS)
    documented = {id(getattr(module, n)) for module in (importlib.import_module(m) for m, _ in sections)
                  for n in public_names(module)}
    for modname in package_modules():
        if modname in {m for m, _ in sections}:
            continue
        module = importlib.import_module(modname)
        new = [n for n in public_names(module) if id(getattr(module, n)) not in documented]
        if new:
            sections.append((modname, _first_line(module).rstrip(".") or modname))
            documented.update(id(getattr(module, n)) for n in new)
    return sections


def github_anchor(heading):
    """The anchor GitHub gives a heading: its text (code marks dropped) lower-cased, every
    character but letters, digits, ``_``, ``-`` and spaces dropped, spaces turned into ``-``."""
    text = heading.strip().lstrip("#").strip().replace("`", "").lower()
    return re.sub(r"[^\w\- ]", "", text).replace(" ", "-")


class Anchors:
    """Unique anchors for a page's headings, as GitHub numbers repeats (``x``, ``x-1``, ``x-2``)."""

    def __init__(self):
        self.seen = {}

    def add(self, heading):
        base = github_anchor(heading)
        n = self.seen.get(base, 0)
        self.seen[base] = n + 1
        return base if n == 0 else f"{base}-{n}"


def _markdown_line(text):
    """A docstring line for a Markdown table cell: reST roles and double backquotes as code."""
    text = re.sub(r":\w+:`~?([^`]+)`", lambda m: f"`{m.group(1).rsplit('.', 1)[-1]}`"
                  if m.group(0).count("~") else f"`{m.group(1)}`", text)
    return text.replace("``", "`").replace("|", "/")


def _public_names_table(entries):
    """The top table: each public name linked to its entry, with its first docstring line."""
    rows = ["| name | module | what it is |", "|---|---|---|"]
    for name, modname, anchor, obj in entries:
        rows.append(f"| [`{name}`](#{anchor}) | `{modname}` | {_markdown_line(_first_line(obj))} |")
    return rows + [""]


def build():
    """The full text of docs/api.md."""
    import qavoid

    wanted = [(n, getattr(qavoid, n)) for n in qavoid.__all__]
    wanted += [(n, getattr(importlib.import_module(m), n)) for m, n in EXTRA_PUBLIC]
    modules = []
    for modname, title in all_sections():
        module = importlib.import_module(modname)  # a missing module is an error: the page must cover it
        modules.append((modname, _markdown_line(title), module))
    # the body first, so that every heading's anchor is known for the tables of contents
    anchors = Anchors()
    for heading in ("# API reference", "## Public names", "## Modules"):
        anchors.add(heading)
    body, module_links, where = [], [], {}
    for modname, title, module in modules:
        heading = f"## {modname}: {title}"
        module_links.append(f"- [`{modname}`: {title}](#{anchors.add(heading)})")
        body += [heading, "", _first_line(module), ""]
        for name in public_names(module):
            obj = getattr(module, name)
            lines = document(f"{modname}.{name}", obj, module)
            for line in lines:
                if line.startswith("#"):
                    anchor = anchors.add(line)
                    if line is lines[0]:
                        where.setdefault(id(obj), (modname, anchor))
            body += lines
    missing = [n for n, obj in wanted if id(obj) not in where]
    if missing:
        raise SystemExit(f"public names with no entry on the page: {missing}")
    entries = [(n, *where[id(obj)], obj) for n, obj in wanted]
    exports = ", ".join(f"`{n}`" for n in qavoid.__all__)
    out = [HEADER, "## Public names", "",
           f"The package exports {exports} (`from qavoid import World`); the table adds "
           + ", ".join(f"`{m}.{n}`" for m, n in EXTRA_PUBLIC) + ".", ""]
    out += _public_names_table(entries)
    out += ["## Modules", ""] + module_links + [""] + body
    text = "\n".join(out)
    return re.sub(r"\n{3,}", "\n\n", text).rstrip() + "\n"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true",
                        help="do not write; exit 1 if the file differs from what would be written")
    parser.add_argument("--output", default=str(API_MD), help="the page to write or check (default docs/api.md)")
    args = parser.parse_args(argv)
    path = pathlib.Path(args.output)
    text = build()
    if args.check:
        current = path.read_text() if path.exists() else ""
        if current != text:
            print(f"{path} is out of date with the docstrings: run `python docs/make_api.py`",
                  file=sys.stderr)
            return 1
        print(f"{path} is up to date")
        return 0
    path.write_text(text)
    print(f"wrote {path} ({len(text.splitlines())} lines)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
