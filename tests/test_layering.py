"""The packages' layering (docs/design.md): no package imports one above it, and no module cycles.

The imports are read from the source (ast), function-level imports included, so a cycle hidden
inside a function still counts.
"""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

#: Each package and the packages it may import; the order is the layering, lowest first.
ALLOWED = {
    "btfcore": set(),
    "acquisition": {"btfcore"},
    "calibration": {"btfcore", "acquisition"},
    "synthesis": {"btfcore", "acquisition"},
    "simulators": {"btfcore", "acquisition"},
    "reprojection": {"btfcore", "acquisition", "calibration", "synthesis"},
    "viewer": {"btfcore", "acquisition", "synthesis"},
    "pipeline": {"btfcore", "acquisition", "calibration", "synthesis", "simulators", "reprojection", "viewer"},
}


def module_name(root, path):
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def module_imports(root, packages):
    """{module: set of imported project modules} for every .py file of `packages` under `root`."""
    modules = {}
    for package in packages:
        for path in sorted((root / package).rglob("*.py")):
            modules[module_name(root, path)] = path
    graph = {}
    for name, path in modules.items():
        is_package = path.name == "__init__.py"
        targets = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                candidates = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = name.split(".")
                    base = base[: len(base) - node.level + (1 if is_package else 0)]
                    prefix = ".".join(base + ([node.module] if node.module else []))
                else:
                    prefix = node.module
                candidates = [prefix] + [f"{prefix}.{alias.name}" for alias in node.names]
            else:
                continue
            for candidate in candidates:
                # the deepest project module the import names (a package's attribute counts as the package)
                while candidate and candidate not in modules:
                    candidate = candidate.rpartition(".")[0]
                if candidate and candidate != name:
                    targets.add(candidate)
        graph[name] = targets
    return graph


def upward_imports(graph, allowed):
    """Lines 'a.b imports c.d' for every import of a package that `allowed` does not permit."""
    found = []
    for module, targets in sorted(graph.items()):
        package = module.split(".")[0]
        for target in sorted(targets):
            other = target.split(".")[0]
            if other != package and other not in allowed.get(package, set()):
                found.append(f"{module} imports {target}")
    return found


def import_cycles(graph):
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index, low, stack, on_stack, cycles = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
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
                cycles.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return cycles


def project_packages():
    return [p for p in ALLOWED if (ROOT / p / "__init__.py").exists()]


def test_no_package_imports_one_above_it():
    graph = module_imports(ROOT, project_packages())
    assert upward_imports(graph, ALLOWED) == []


def test_no_import_cycles_between_modules():
    graph = module_imports(ROOT, project_packages())
    assert import_cycles(graph) == []


def test_every_package_of_the_distribution_has_a_layer():
    on_disk = {p.parent.name for p in ROOT.glob("*/__init__.py")} - {"tests", "benchmarks"}
    assert on_disk <= set(ALLOWED), f"packages without a layer in ALLOWED: {sorted(on_disk - set(ALLOWED))}"


def _tree(root, files):
    for relative, text in files.items():
        path = root / relative
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)


def test_the_check_finds_a_deliberately_upward_import(tmp_path):
    _tree(
        tmp_path,
        {
            "btfcore/__init__.py": "",
            "btfcore/errors.py": "def fail():\n    from synthesis.enlarge import enlarge  # upward, in a function\n",
            "synthesis/__init__.py": "",
            "synthesis/enlarge.py": "from btfcore.errors import fail\n",
        },
    )
    graph = module_imports(tmp_path, ["btfcore", "synthesis"])
    assert upward_imports(graph, ALLOWED) == ["btfcore.errors imports synthesis.enlarge"]
    assert import_cycles(graph) == [["btfcore.errors", "synthesis.enlarge"]]


def test_the_check_finds_a_cycle_through_relative_imports(tmp_path):
    _tree(
        tmp_path,
        {
            "pipeline/__init__.py": "",
            "pipeline/cli.py": "from .commands import run\n",
            "pipeline/commands/__init__.py": "",
            "pipeline/commands/run.py": "def main():\n    from pipeline import cli\n",
        },
    )
    graph = module_imports(tmp_path, ["pipeline"])
    assert upward_imports(graph, ALLOWED) == []
    assert import_cycles(graph) == [["pipeline.cli", "pipeline.commands.run"]]
