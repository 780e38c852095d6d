"""The package's shape: no private name used outside its module, small modules, light agents.

The checks read the source with ``ast`` (nothing is imported but in the subprocess tests), so a
failure names the file and line to fix.
"""
import ast
import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "qavoid"
MAX_LINES = 420

# Files with private names of other modules or more than MAX_LINES lines still to be fixed:
# the first tests below leave them out, the second ones include them. Remove a file from here
# once it is fixed.
PENDING_PRIVATE = set()
PENDING_LONG = set()


def module_name(path):
    """``qavoid/pi/sim/board.py`` -> ``qavoid.pi.sim.board``; a package's ``__init__.py`` -> the package."""
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def package_files():
    return sorted(PACKAGE.rglob("*.py"))


MODULES = {module_name(p) for p in package_files()}


def is_private(name):
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def absolute(node, here, is_package):
    """The absolute module name of an ``ImportFrom`` node in module ``here``."""
    if not node.level:
        return node.module or ""
    base = here.split(".") if is_package else here.split(".")[:-1]
    base = base[:len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def private_uses(path):
    """``(line, text)`` of every private name of another qavoid module that ``path`` uses.

    Two forms: ``from qavoid.X import _name`` and ``M._name`` where ``M`` is (an attribute chain
    from) a name bound to a qavoid module by an import; ``self._name`` and the like are not
    module attributes and are not looked at.
    """
    here = module_name(path)
    is_package = path.name == "__init__.py"
    tree = ast.parse(path.read_text(), str(path))
    bound = {}                                    # local name -> qavoid module it names
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] != "qavoid":
                    continue
                if alias.asname:
                    bound[alias.asname] = alias.name
                else:
                    bound["qavoid"] = "qavoid"
        elif isinstance(node, ast.ImportFrom):
            source = absolute(node, here, is_package)
            if source.split(".")[0] != "qavoid":
                continue
            for alias in node.names:
                if is_private(alias.name) and source != here:
                    found.append((node.lineno, f"from {source} import {alias.name}"))
                if f"{source}.{alias.name}" in MODULES:
                    bound[alias.asname or alias.name] = f"{source}.{alias.name}"

    def module_of(expr):
        """The qavoid module an expression names (``m``, ``qavoid.x.y``), or None."""
        if isinstance(expr, ast.Name):
            return bound.get(expr.id)
        if isinstance(expr, ast.Attribute):
            parent = module_of(expr.value)
            if parent is not None and f"{parent}.{expr.attr}" in MODULES:
                return f"{parent}.{expr.attr}"
        return None

    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and is_private(node.attr):
            owner = module_of(node.value)
            if owner is not None and owner != here:
                found.append((node.lineno, f"{ast.unparse(node.value)}.{node.attr} ({owner})"))
    return sorted(set(found))


def relative(path):
    return path.relative_to(ROOT).as_posix()


def private_offenders(files):
    return [f"{relative(p)}:{line}: {text}" for p in files for line, text in private_uses(p)]


def long_modules(files):
    out = []
    for p in files:
        n = len(p.read_text().splitlines())
        if n > MAX_LINES:
            out.append(f"{relative(p)}: {n} lines")
    return out


# -- the checker itself, on hand-written sources -----------------------------------------------

def test_the_checker_finds_private_imports_and_attributes_of_other_modules(tmp_path, monkeypatch):
    pkg = tmp_path / "qavoid"
    (pkg / "pi").mkdir(parents=True)
    for name in ("__init__.py", "a.py", "b.py", "pi/__init__.py", "pi/c.py"):
        (pkg / name).write_text("")
    (pkg / "a.py").write_text(
        "import qavoid.b as bee\n"
        "import qavoid.pi.c\n"
        "from qavoid import b\n"
        "from qavoid.b import _hidden, shown\n"
        "from .b import _other\n"
        "from qavoid.a import _mine\n"
        "def f(self, x):\n"
        "    self._cache = x._field\n"
        "    return bee._one, b._two, qavoid.pi.c._three, b.shown, bee.__name__, shown._x\n")
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    monkeypatch.setattr(sys.modules[__name__], "MODULES",
                        {"qavoid", "qavoid.a", "qavoid.b", "qavoid.pi", "qavoid.pi.c"})
    assert private_uses(pkg / "a.py") == [
        (4, "from qavoid.b import _hidden"), (5, "from qavoid.b import _other"),
        (9, "b._two (qavoid.b)"), (9, "bee._one (qavoid.b)"), (9, "qavoid.pi.c._three (qavoid.pi.c)")]


# -- the package -------------------------------------------------------------------------------

def test_no_module_uses_a_private_name_of_another_outside_the_files_still_pending():
    files = [p for p in package_files() if relative(p) not in PENDING_PRIVATE]
    offenders = private_offenders(files)
    assert not offenders, "private names used outside their module:\n" + "\n".join(offenders)


def test_no_module_uses_a_private_name_of_another():
    offenders = private_offenders(package_files())
    assert not offenders, "private names used outside their module:\n" + "\n".join(offenders)


def test_no_module_outside_the_files_still_pending_passes_420_lines():
    over = long_modules([p for p in package_files() if relative(p) not in PENDING_LONG])
    assert not over, f"modules over {MAX_LINES} lines:\n" + "\n".join(over)


def test_no_module_of_qavoid_passes_420_lines():
    over = long_modules(package_files())
    assert not over, f"modules over {MAX_LINES} lines:\n" + "\n".join(over)


@pytest.mark.parametrize("agent", ["qavoid.qtable", "qavoid.mlpq"])
def test_importing_an_agent_does_not_load_the_simulator(agent):
    code = (f"import sys, {agent}\n"
            "print(' '.join(sorted(m for m in sys.modules if m.startswith('qavoid'))))")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                            check=True)
    loaded = set(result.stdout.split())
    assert agent in loaded
    assert not loaded & {"qavoid.scene", "qavoid.engine", "qavoid.world"}, sorted(loaded)
