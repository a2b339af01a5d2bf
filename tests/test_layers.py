"""The package layering in docs/architecture.md, checked from the source.

Every `import` of agrilog and cli is read with `ast`, at module level and inside functions
(and under `if TYPE_CHECKING:`, which is not exempt), and mapped to the part of agrilog it
names: a subpackage (`agrilog.model`), a top-level module (`agrilog.fleet`) or the CLI. No two
parts may import each other, directly or round a longer loop, and each part imports only the
parts of lower layers in LAYERS.
"""

from __future__ import annotations

import ast
import functools
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# Bottom-up; a part may import only parts of strictly lower layers. Keep in step with
# docs/architecture.md ("Layers: what each may import").
LAYERS: list[set[str]] = [
    {"agrilog", "errors", "progress"},
    {"manifest", "fleet", "reports"},
    {"logs", "geo", "hough"},
    {"runs", "simulation"},
    {"datasets"},
    {"labels"},
    {"model"},
    {"evaluation"},
    {"navigation", "review"},
    {"pipeline", "compile_kernels"},
    {"cli"},
    {"__main__"},
]
RANK = {part: rank for rank, parts in enumerate(LAYERS) for part in parts}


@functools.cache
def _modules() -> dict[str, Path]:
    """Dotted module name -> file, for agrilog/ and cli/ (installed as agrilog.cli)."""
    modules = {}
    for base, prefix in ((ROOT / "agrilog", ("agrilog",)), (ROOT / "cli", ("agrilog", "cli"))):
        for path in sorted(base.rglob("*.py")):
            parts = prefix + path.relative_to(base).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            modules[".".join(parts)] = path
    return modules


@functools.cache  # parsed once per process: every layer test reads the same graph
def _imported(module: str, path: Path) -> list[tuple[str, int]]:
    """Every agrilog name `module` imports (modules, and `from` names), with the line, anywhere."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                names = [".".join(base + ([node.module] if node.module else []))]
            else:
                names = [node.module or ""]
            # `from agrilog.labels import zones` imports the module agrilog.labels.zones
            submodules = (f"{names[0]}.{alias.name}" for alias in node.names)
            names += [name for name in submodules if name in _modules()]
        else:
            continue
        found += [(name, node.lineno) for name in names if name.split(".")[0] == "agrilog"]
    return found


def _part(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "agrilog"


@functools.cache
def _edges() -> dict[tuple[str, str], list[str]]:
    """(importing part, imported part) -> where, for every import across parts."""
    edges: dict[tuple[str, str], list[str]] = {}
    for module, path in _modules().items():
        for name, line in _imported(module, path):
            source, target = _part(module), _part(name)
            if source != target:
                where = f"{path.relative_to(ROOT)}:{line} imports {name}"
                edges.setdefault((source, target), []).append(where)
    return edges


def _cycles(edges: dict[tuple[str, str], list[str]]) -> list[list[str]]:
    """Strongly connected groups of more than one part (Tarjan)."""
    graph: dict[str, set[str]] = {}
    for source, target in edges:
        graph.setdefault(source, set()).add(target)
        graph.setdefault(target, set())
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    groups: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        for nxt in sorted(graph[node]):
            if nxt not in index:
                visit(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in stack:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            group = []
            while True:
                member = stack.pop()
                group.append(member)
                if member == node:
                    break
            if len(group) > 1:
                groups.append(sorted(group))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return groups


def test_the_checker_sees_function_level_and_type_checking_imports(tmp_path: Path) -> None:
    source = tmp_path / "m.py"
    source.write_text(
        "from typing import TYPE_CHECKING\n"
        "if TYPE_CHECKING:\n    from agrilog.model.train import EpochStats\n"
        "def f():\n    from agrilog.reports import html\n"
        "from .sibling import x\n"
    )
    found = {name for name, _ in _imported("agrilog.labels.m", source)}
    assert {"agrilog.model.train", "agrilog.reports.html", "agrilog.labels.sibling"} <= found
    assert _cycles({("a", "b"): [], ("b", "c"): [], ("c", "a"): [], ("c", "d"): []}) == [
        ["a", "b", "c"]
    ]


def test_every_part_has_a_layer() -> None:
    parts = {_part(module) for module in _modules()}
    assert parts - RANK.keys() == set(), "add the new part to LAYERS and docs/architecture.md"


def test_no_import_cycle_between_parts() -> None:
    edges = _edges()
    lines = []
    for group in _cycles(edges):
        lines.append(" <-> ".join(group))
        for (source, target), where in sorted(edges.items()):
            if source in group and target in group:
                lines += [f"    {w}" for w in where]
    assert not lines, "import cycles:\n" + "\n".join(lines)


@pytest.mark.parametrize("rank", range(len(LAYERS)), ids=lambda r: "+".join(sorted(LAYERS[r])))
def test_parts_import_only_lower_layers(rank: int) -> None:
    wrong = [
        where
        for (source, target), wheres in sorted(_edges().items())
        if source in LAYERS[rank] and RANK.get(target, len(LAYERS)) >= rank
        for where in wheres
    ]
    assert not wrong, "imports from the same or a higher layer:\n" + "\n".join(wrong)


def test_every_subpackage_is_installed() -> None:
    """pyproject.toml lists the packages by hand; a new part left out is missing from the wheel."""
    block = re.search(r"^packages = \[(.*?)\]", (ROOT / "pyproject.toml").read_text(), re.M | re.S)
    assert block is not None
    listed = set(re.findall(r'"([\w.]+)"', block.group(1)))
    on_disk = {"agrilog"} | {
        f"agrilog.{path.parent.name}" for path in (ROOT / "agrilog").glob("*/__init__.py")
    }
    assert on_disk - listed == set()


def test_no_import_cycle_between_modules() -> None:
    modules = _modules()
    edges: dict[tuple[str, str], list[str]] = {}
    for module, path in modules.items():
        for name, line in _imported(module, path):
            if name in modules and name != module:
                edges.setdefault((module, name), []).append(f"{path.relative_to(ROOT)}:{line}")
    cycles = _cycles(edges)
    assert not cycles, f"module import cycles: {cycles}"


def test_the_install_step_removes_every_cached_kernel_and_nothing_else(tmp_path):
    # numba checks a cached kernel only against its own file, not against the constants it froze
    # from other modules: the install step starts from an empty cache.
    from agrilog.compile_kernels import clear_cache

    cached = [
        tmp_path / "runs" / "__pycache__" / "cloud_pass._pass-172.py311.nbi",
        tmp_path / "runs" / "__pycache__" / "cloud_pass._pass-172.py311.1.nbc",
        tmp_path / "hough" / "__pycache__" / "transform.hough_votes-90.py311.2.nbc",
    ]
    kept = [
        tmp_path / "runs" / "__pycache__" / "cloud_pass.cpython-311.pyc",
        tmp_path / "runs" / "cloud_pass.py",
    ]
    for path in cached + kept:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(b"x")
    assert clear_cache(tmp_path) == len(cached)
    assert not any(p.exists() for p in cached) and all(p.exists() for p in kept)
