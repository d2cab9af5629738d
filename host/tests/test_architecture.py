"""The layering of the tree, checked on every run (DESIGN.md, README "Layout").

The import graph is read from the source with `ast`, every import counted, at module level
or inside a function: a function-level import cannot hide a circle from this check.
"""

from __future__ import annotations

import ast
import os

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
# package -> its folder; tests, tools and the MicroPython scripts (mp_*) are not production code
PACKAGES = {
    "hybridctl": os.path.join(ROOT, "host", "hybridctl"),
    "boardsim": os.path.join(ROOT, "host", "boardsim"),
    "firmware": os.path.join(ROOT, "firmware"),
    "protocol": os.path.join(ROOT, "protocol"),
}
# who may import the simulated world: the rig factory (the registry), the demo, the evaluation
# (and its command line's replay of the recordings in the physics)
SIM_IMPORTERS = ("hybridctl.devices", "hybridctl.demo", "hybridctl.eval", "hybridctl.cli.evaluate")
# host modules that may import the firmware or its fakes: to run them, or their control
# tables; the physics rig's servo bus (its simulated servos wind the physics' tendons); the
# lockstep simulation (it runs the emulated board one period at a time on its stepped clock);
# the replays (the recordings' servos, their control tables, as the physics' winders)
FIRMWARE_IMPORTERS = (
    "hybridctl.emulator",
    "hybridctl.servo_tools",
    "hybridctl.sim.coupling",
    "hybridctl.sim.lockstep",
    "hybridctl.sim.replay",
)


def _modules() -> dict[str, str]:
    out = {}
    for pkg, folder in PACKAGES.items():
        for base, dirs, files in os.walk(folder):
            dirs[:] = [d for d in dirs if d not in ("tests", "__pycache__", "tasks")]
            for f in files:
                if f.endswith(".py") and not f.startswith("mp_"):
                    rel = os.path.relpath(os.path.join(base, f), folder)[:-3].replace(os.sep, ".")
                    name = pkg if rel == "__init__" else f"{pkg}.{rel.removesuffix('.__init__')}"
                    out[name] = os.path.join(base, f)
    return out


MODULES = _modules()


def _resolve(mod: str, path: str, node: ast.ImportFrom) -> str:
    if not node.level:
        return node.module or ""
    pkg = mod if path.endswith("__init__.py") else mod.rsplit(".", 1)[0]
    for _ in range(node.level - 1):
        pkg = pkg.rsplit(".", 1)[0]
    return f"{pkg}.{node.module}" if node.module else pkg


def _target(name: str) -> str | None:
    """The module of ours that an imported name lives in (a module, or a name in one)."""
    while name:
        if name in MODULES:
            return name
        name = name.rpartition(".")[0]
    return None


def _imports(mod: str, path: str) -> list[tuple[str, int, bool, str]]:
    """(imported module of ours, line, inside a function, the source line) for every import."""
    src = open(path, encoding="utf-8").read()
    lines = src.splitlines()
    tree = ast.parse(src)
    nested: set[int] = set()
    for fn in ast.walk(tree):
        if isinstance(fn, ast.FunctionDef | ast.AsyncFunctionDef):
            for n in ast.walk(fn):
                if isinstance(n, ast.Import | ast.ImportFrom):
                    nested.add(id(n))
    out = []
    for n in ast.walk(tree):
        if isinstance(n, ast.Import):
            names = [a.name for a in n.names]
        elif isinstance(n, ast.ImportFrom):
            base = _resolve(mod, path, n)
            names = [f"{base}.{a.name}" for a in n.names]
        else:
            continue
        for name in names:
            t = _target(name)
            if t is not None and t != mod:
                out.append((t, n.lineno, id(n) in nested, lines[n.lineno - 1]))
    return out


GRAPH = {m: _imports(m, p) for m, p in MODULES.items()}


def test_the_graph_covers_the_package():
    assert "hybridctl.cli" in GRAPH and "hybridctl.sim.rig" in GRAPH and "boardsim.core" in GRAPH
    assert ("hybridctl.transport.core", True) not in {(t, f) for t, _l, f, _s in GRAPH["hybridctl.demos"]}
    assert any(t == "hybridctl.sim.rig" for t, *_ in GRAPH["hybridctl.devices"])  # function-level ones are seen


def _cycles() -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w, *_ in GRAPH[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in GRAPH:
        if v not in index:
            visit(v)
    return out


def test_no_import_circles():
    assert _cycles() == [], "import circles (each a set of modules that import each other)"


def test_only_the_rig_factory_the_demo_and_the_evaluation_import_the_simulation():
    bad = [
        f"{m}:{line} imports {t}"
        for m, imps in GRAPH.items()
        for t, line, _f, _s in imps
        if t.startswith("hybridctl.sim") and not m.startswith("hybridctl.sim") and not m.startswith(SIM_IMPORTERS)
    ]
    assert bad == []


@pytest.mark.parametrize(
    "layer,may_import",
    [
        ("protocol", ("protocol",)),
        ("firmware", ("firmware", "protocol")),
        ("boardsim", ("boardsim", "firmware", "protocol")),
    ],
)
def test_the_lower_layers_import_nothing_above_them(layer, may_import):
    bad = [
        f"{m}:{line} imports {t}"
        for m, imps in GRAPH.items()
        if m.split(".")[0] == layer
        for t, line, _f, _s in imps
        if t.split(".")[0] not in may_import
    ]
    assert bad == []


def test_only_the_emulator_and_the_servo_tools_reach_into_the_firmware():
    bad = [
        f"{m}:{line} imports {t}"
        for m, imps in GRAPH.items()
        if m.startswith("hybridctl")
        for t, line, _f, _s in imps
        if t.split(".")[0] in ("firmware", "boardsim") and not m.startswith(FIRMWARE_IMPORTERS)
    ]
    assert bad == []


def test_function_level_imports_of_our_modules_say_why():
    """Our own modules are imported at the top of a module, where a circle would show; an
    import inside a function is marked `# lazy:` with its reason (an optional extra, the
    simulation on the hardware path). The command line is exempt: it imports the library
    inside each command so that `--help` stays fast."""
    bad = [
        f"{m}:{line}: {src.strip()}"
        for m, imps in GRAPH.items()
        if m.startswith("hybridctl") and not m.startswith("hybridctl.cli")
        for _t, line, nested, src in imps
        if nested and "# lazy:" not in src and "# lazy:" not in open(MODULES[m]).read().splitlines()[line - 2]
    ]
    assert bad == []


def test_no_module_takes_a_private_name_from_another_package():
    bad = []
    for m, path in MODULES.items():
        for n in ast.walk(ast.parse(open(path, encoding="utf-8").read())):
            if isinstance(n, ast.ImportFrom) and n.module:
                src = _resolve(m, path, n)
                theirs = MODULES.get(src) or MODULES.get(src.rpartition(".")[0])
                if theirs is not None and os.path.dirname(theirs) != os.path.dirname(path):
                    bad += [f"{m} takes {src}.{a.name}" for a in n.names if a.name.startswith("_") and a.name != "__version__"]
    assert bad == []


def test_only_the_board_hal_and_main_touch_machine():
    allowed = {"firmware.hal.rp2040", "firmware.main"}
    bad = []
    for m, path in MODULES.items():
        for n in ast.walk(ast.parse(open(path, encoding="utf-8").read())):
            names = (
                [a.name for a in n.names] if isinstance(n, ast.Import) else [n.module] if isinstance(n, ast.ImportFrom) else []
            )
            if "machine" in names and m not in allowed:
                bad.append(m)
    assert bad == []
