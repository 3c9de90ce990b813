"""The package's own import graph: one way from the processes down to the config, no cycle."""

from __future__ import annotations

import ast
import functools
import pickle
import subprocess
import sys
from pathlib import Path

from controller.config.load import load

ROOT = Path(__file__).resolve().parents[2]

# Lower imports nothing higher; a module may also import its own package's modules.
# hal is the floor: a backend (ours or a third party's) needs nothing but hal, whose field DSL
# (hal.schema) and platform maths (hal.kinematics) the controller builds on.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("hal",),
    (
        "controller.config.records",
        "controller.config.fuzzy_records",
        "controller.config.fuzzy_tables",
        "controller.config.safe_yaml",
    ),
    ("controller.law", "controller.ipc"),
    ("controller.rig",),
    (
        "controller.config.load",
        "controller.config.backend",
        "controller.config.checks",
        "controller.config.law_sections",
    ),
    ("controller.loop",),
    ("controller.companion", "controller.emulate", "controller.console", "controller.commission"),
    ("controller.bench", "controller.can_map"),
    ("controller.cli", "controller.ctl"),
)
OURS = ("controller", "hal")


def _modules() -> dict[str, Path]:
    found = {}
    for top in OURS:
        for path in (ROOT / top).rglob("*.py"):
            parts = path.relative_to(ROOT).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            found[name] = path
    return found


def _is_type_checking(node: ast.If) -> bool:
    return isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING"


@functools.cache
def _imports(path: Path, module: str) -> tuple[set[str], list[str]]:
    """(our modules imported at module level, our modules imported inside a function). Each
    module parsed once for the tests that read it (three parses of every module cost
    ~2.5 CPU-s); the callers only read what it returns."""
    tree = ast.parse(path.read_text(), str(path))
    top, inner = set(), []

    def names(node: ast.AST) -> list[str]:
        if isinstance(node, ast.Import):
            return [a.name for a in node.names]
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            subs = [f"{node.module}.{a.name}" for a in node.names]
            return [s if s in MODULES else node.module for s in subs]
        return []

    def visit(node: ast.AST, in_function: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _is_type_checking(child):
                continue
            func = in_function or isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef)
            for name in names(child):
                if name.split(".")[0] in OURS:
                    (inner.append(name) if func else top.add(name))
            visit(child, func)

    visit(tree, False)
    return top, inner


MODULES = _modules()


def _resolve(name: str) -> str | None:
    """The module ``name`` refers to (``pkg.mod.attr`` → ``pkg.mod``)."""
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def _rank(module: str) -> int:
    best, rank = "", -1
    for i, layer in enumerate(LAYERS):
        for prefix in layer:
            hit = module == prefix or module.startswith(prefix + ".")
            if hit and len(prefix) > len(best):
                best, rank = prefix, i
    return rank


def _package(module: str) -> str:
    """``controller.<sub>`` or ``hal``: imports inside one package may go sideways."""
    parts = module.split(".")
    return ".".join(parts[:2]) if parts[0] == "controller" else parts[0]


@functools.cache
def _graph() -> dict[str, set[str]]:
    graph = {}
    for module, path in MODULES.items():
        top, _ = _imports(path, module)
        graph[module] = {m for m in map(_resolve, top) if m and m != module}
    return graph


def test_every_module_of_the_package_has_a_layer() -> None:
    packages = {m for m, path in MODULES.items() if path.name == "__init__.py"}
    assert [m for m in MODULES if _rank(m) < 0 and m not in packages] == []


def test_imports_point_down_the_layers_only() -> None:
    upward = [
        f"{module} ({_rank(module)}) imports {dep} ({_rank(dep)})"
        for module, deps in _graph().items()
        for dep in deps
        if MODULES[dep].name != "__init__.py"
        and (
            _rank(dep) > _rank(module)
            or (_rank(dep) == _rank(module) and _package(dep) != _package(module))
        )
    ]
    assert upward == []


def test_the_import_graph_has_no_cycle() -> None:
    graph, done, stack = _graph(), set(), []

    def walk(node: str) -> list[str] | None:
        if node in stack:
            return [*stack[stack.index(node) :], node]
        if node in done:
            return None
        stack.append(node)
        for dep in sorted(graph.get(node, ())):
            cycle = walk(dep)
            if cycle:
                return cycle
        stack.pop()
        done.add(node)
        return None

    cycles = [c for c in (walk(m) for m in sorted(graph)) if c]
    assert cycles == []


def test_no_module_imports_the_package_inside_a_function() -> None:
    inner = [
        f"{module}: {name}"
        for module, path in MODULES.items()
        for name in _imports(path, module)[1]
    ]
    assert inner == []


def test_no_hal_module_names_the_controller_anywhere() -> None:
    """Type-checking and function-level imports count too: hal must stand alone."""
    named = []
    for module, path in MODULES.items():
        if module.split(".")[0] != "hal":
            continue
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                targets = [node.module]
            else:
                continue
            named += [f"{module}: {t}" for t in targets if t.split(".")[0] == "controller"]
    assert named == []


HAL_MODULES = ["hal", "hal.base", "hal.registry", "hal.schema", "hal.kinematics", "hal.sim"]
HAL_MODULES += ["hal.daq", "hal.can"]


def printed_by_child(probe: str) -> str:
    """What ``probe`` prints in a fresh interpreter started in the checkout (it must exit 0)."""
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    return out.stdout.strip()


def test_importing_the_hal_pulls_in_nothing_of_the_controller() -> None:
    """Each module imported in turn in one child (not a child each: ~0.2 CPU-s a start), the
    controller's modules in sys.modules read after each: an import that pulls one in is
    named, those before it having pulled in none."""
    probe = (
        "import importlib, sys\n"
        f"for module in {HAL_MODULES!r}:\n"
        "    importlib.import_module(module)\n"
        "    ours = [m for m in sys.modules if m.split('.')[0] == 'controller']\n"
        "    if ours:\n"
        "        print(module, 'pulls in', ','.join(ours))\n"
        "        break\n"
    )
    assert printed_by_child(probe) == ""


def test_a_daemon_start_imports_neither_the_commissioning_procedure_nor_the_daq_backend() -> None:
    """Every ``stewartd`` process imports controller.cli: the procedure (for its test names) and
    hal.daq (for check-config's device check) cost each daemon start ~20 ms of CPU."""
    probe = (
        "import sys, controller.cli; "
        "print(','.join(m for m in sys.modules if m in ('controller.commission.procedure', "
        "'controller.commission.identify', 'controller.companion.unit_check', 'hal.daq')))"
    )
    assert printed_by_child(probe) == ""


def test_a_loop_process_imports_neither_yaml_nor_the_installed_metadata(tmp_path: Path) -> None:
    """The loop process unpickles the companion's config and builds its backend and law: it
    reads no file, and a built-in backend and law need no scan of the entry points. YAML,
    importlib.resources and importlib.metadata cost each loop start ~55 ms of CPU."""
    config = tmp_path / "config.pickle"
    config.write_bytes(pickle.dumps(load(ROOT / "config" / "sim.yaml")))
    probe = (
        "import pickle, sys, controller.loop.process; "
        "from controller.config.backend import make_backend; "
        "from controller.law.channels import make_channels; "
        f"config = pickle.loads(open({str(config)!r}, 'rb').read()); "
        "make_backend(config), make_channels(config); "
        "print(','.join(m for m in ('yaml', 'importlib.resources', 'importlib.metadata') "
        "if m in sys.modules))"
    )
    assert printed_by_child(probe) == ""
