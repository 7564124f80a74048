"""The libraries' import graph has no circles.

Every import of every module of ``torchfuzzy`` and ``arm_env`` counts: at the top, inside
functions (deferred) and under ``TYPE_CHECKING`` — a circle that only a deferred import
closes is still two modules that cannot be read, or moved, one without the other.
"""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LIBRARIES = ("torchfuzzy", "arm_env")


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def library_modules() -> dict[str, Path]:
    return {module_name(p): p for lib in LIBRARIES for p in (ROOT / lib).rglob("*.py")}


def import_targets(name: str, path: Path) -> set[str]:
    """Every absolute dotted name module ``name`` (at ``path``) imports, anywhere in its
    body: relative imports resolved, ``from a import b`` giving both ``a`` and ``a.b`` (the
    module a.b, where b is one)."""
    package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    targets = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else []
            prefix = ".".join(base + ([node.module] if node.module else []))
            targets |= {prefix} | {f"{prefix}.{alias.name}" for alias in node.names}
    return targets


def imported(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The library modules that ``name`` (at ``path``) imports."""

    def resolve(dotted: str) -> str | None:  # the longest prefix that is a library module
        parts = dotted.split(".")
        for k in range(len(parts), 0, -1):
            if (candidate := ".".join(parts[:k])) in modules:
                return candidate
        return None

    resolved = {resolve(t) for t in import_targets(name, path)}
    return {m for m in resolved if m is not None and m != name}


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_the_check_finds_a_circle_where_there_is_one():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert circles(graph) == [["a", "b", "c"]]


def test_the_libraries_import_no_module_that_imports_them_back():
    modules = library_modules()
    assert {"torchfuzzy.fis", "torchfuzzy.rules", "arm_env.world.ccd"} <= set(modules)
    graph = {name: imported(name, path, modules) for name, path in modules.items()}
    # the walk sees deferred imports: the FIS's FLL methods import the FLL module in a body
    assert "torchfuzzy.fll" in graph["torchfuzzy.fis"]
    assert circles(graph) == []


def test_neither_library_imports_the_scripts_tooling():
    assert (ROOT / "experiment_tools" / "experiment.py").is_file()
    importers = sorted(
        name
        for name, path in library_modules().items()
        if any(t.split(".")[0] == "experiment_tools" for t in import_targets(name, path))
    )
    assert importers == []
    # the tooling does import the libraries (so the check above is not vacuous)
    tooling = import_targets("experiment_tools.arm_runs", ROOT / "experiment_tools" / "arm_runs.py")
    assert "arm_env.world.sim" in tooling


# arm_env's parts, each importing only the parts before it (and torchfuzzy)
ARM_PARTS = ("world", "planning", "pictures", "exploration", "control", "harness", "adapters")


def test_each_part_of_arm_env_imports_only_the_parts_below_it():
    modules = library_modules()
    flat = [n for n in modules if n.count(".") == 1 and n.split(".")[1] not in ARM_PARTS]
    assert flat == [n for n in flat if not n.startswith("arm_env.")], "a module outside the parts"
    assert {p for n in modules if n.startswith("arm_env.") for p in [n.split(".")[1]]} == set(
        ARM_PARTS
    )
    upward = []
    for name, path in modules.items():
        if name.count(".") < 1 or not name.startswith("arm_env."):
            continue  # the package's __init__ gathers the public names of every part
        part = ARM_PARTS.index(name.split(".")[1])
        for target in imported(name, path, modules):
            if target.startswith("arm_env.") and ARM_PARTS.index(target.split(".")[1]) > part:
                upward.append(f"{name} -> {target}")
    assert upward == []
