"""The layering inside core, read from the source with ast (every import,
those inside functions too, and module paths named as strings for importlib):

- no module of core imports core.bench, except core.bench itself and the
  command line (core.cli, which lists the bench's subcommand by name);
- core's modules import one another without a cycle, so no family loops back
  up to one that imports it (as render and bench, or tiles and sampling, did).

tests/service/test_layering.py has the package-level rules (core imports no
service, worker or service stack)."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import core

ROOT = Path(core.__file__).resolve().parent
MODULE_PATH = re.compile(r"core(\.\w+)+")
#: The modules outside core.bench that may import it: the command line.
BENCH_IMPORTERS = {"core.cli"}


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module_name(p): p for p in sorted(ROOT.rglob("*.py"))}


def _owner(name: str) -> str | None:
    """The core module ``name`` lives in (a module, or a name inside one)."""
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def _is_main_block(node) -> bool:
    """``if __name__ == "__main__":``, which runs a module as a script, never on import."""
    t = node.test if isinstance(node, ast.If) else None
    return (isinstance(t, ast.Compare) and isinstance(t.left, ast.Name) and t.left.id == "__name__"
            and len(t.comparators) == 1 and isinstance(t.comparators[0], ast.Constant)
            and t.comparators[0].value == "__main__")


def _nodes(tree, main_blocks: bool):
    todo = [tree]
    while todo:
        node = todo.pop()
        yield node
        todo.extend(c for c in ast.iter_child_nodes(node) if main_blocks or not _is_main_block(c))


def imports_of(source: str, package: str = "", *, main_blocks: bool = True) -> set[str]:
    """The core modules a module's source imports: ``import``, ``from``
    (relative ones resolved against ``package``) and strings that are a core
    module's dotted path (importlib.import_module, the CLI's list).
    ``main_blocks`` False leaves out the ``if __name__ == "__main__":`` blocks."""
    found = set()
    for node in _nodes(ast.parse(source), main_blocks):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(up + ([base] if base else []))
            # a submodule where the name is one (``from core.render import tiles``), else the module named
            names = [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base for a in node.names]
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) and MODULE_PATH.fullmatch(node.value):
            names = [node.value]
        for name in names:
            owner = _owner(name)
            if owner and owner != "core":
                found.add(owner)
    return found


def _package_of(name: str) -> str:
    return name if MODULES[name].name == "__init__.py" else name.rpartition(".")[0]


#: module -> the core modules it imports anywhere (a script's main block included)
GRAPH = {name: imports_of(path.read_text(encoding="utf-8"), _package_of(name)) - {name}
         for name, path in MODULES.items()}
#: the same without the main blocks: what importing the module can import
ON_IMPORT = {name: imports_of(path.read_text(encoding="utf-8"), _package_of(name), main_blocks=False) - {name}
             for name, path in MODULES.items()}


def _in_bench(name: str) -> bool:
    return name == "core.bench" or name.startswith("core.bench.")


def test_the_walker_sees_every_kind_of_import():
    src = (
        "import core.render.tiles\n"
        "def f():\n"
        "    from core.bench.error import error_curve\n"
        "    from . import camera\n"
        "MODULES = ('core.accel.query',)\n"
        "DOC = 'core.bench is mentioned in prose, not imported'\n"
        "if __name__ == '__main__':\n"
        "    from core.cli import main\n"
    )
    seen = {"core.render.tiles", "core.bench.error", "core.render.camera", "core.accel.query"}
    assert imports_of(src, "core.render", main_blocks=False) == seen
    assert imports_of(src, "core.render") == seen | {"core.cli"}
    # and on the tree: a function-level import, and the CLI's list of subcommands by name
    assert "core.render.sampling" in GRAPH["core.render.tiles"]
    assert "core.bench.cli" in GRAPH["core.cli"]


def test_no_module_of_core_imports_the_bench_but_the_bench_and_the_cli():
    offenders = {name: sorted(filter(_in_bench, deps)) for name, deps in GRAPH.items()
                 if not _in_bench(name) and name not in BENCH_IMPORTERS and any(map(_in_bench, deps))}
    assert not offenders, f"core modules importing core.bench: {offenders}"


def test_core_modules_import_one_another_without_a_cycle():
    """A script's main block may call back up (``python -m core.bench.cli``
    runs core.cli's main); nothing that importing a module runs may."""
    state, path, cycles = {}, [], []

    def visit(name):
        state[name] = "open"
        path.append(name)
        for dep in sorted(ON_IMPORT[name]):
            if state.get(dep) == "open":
                cycles.append(path[path.index(dep):] + [dep])
            elif dep not in state:
                visit(dep)
        path.pop()
        state[name] = "done"

    for name in sorted(ON_IMPORT):
        if name not in state:
            visit(name)
    assert not cycles, "import cycles in core: " + "; ".join(" -> ".join(c) for c in cycles)
