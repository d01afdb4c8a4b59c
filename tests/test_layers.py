"""The package's import rules, read from the source with ``ast`` (no module is imported).

Each top-level part of ``aquastereo`` sits on a floor; a module imports modules of its own part or of
parts on lower floors, never one above or beside it, and no two files import each other (directly
or round a longer circle). Function-level imports count as well: a lazy import is still a
dependency. ``from PKG import SUBMODULE`` is a dependency on the submodule, not on the package.

    floor -1 the package root (aquastereo/__init__.py: its version)
    floor 0  errors, progress, compat, versions
    floor 1  sample, quality (image statistics)
    floor 2  geometry, io
    floor 3  media, sources
    floor 4  render
    floor 5  diffusion, stereo
    floor 6  check, distill
    floor 7  generate
    floor 8  experiments, info
    floor 9  cli (nothing imports it)
"""

import ast
from collections import defaultdict
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "aquastereo"
FLOORS = {
    "(root)": -1, "errors": 0, "progress": 0, "compat": 0, "versions": 0,
    "sample": 1, "quality": 1,
    "geometry": 2, "io": 2,
    "media": 3, "sources": 3,
    "render": 4,
    "diffusion": 5, "stereo": 5,
    "check": 6, "distill": 6,
    "generate": 7,
    "experiments": 8, "info": 8,
    "cli": 9,
}


def _modules() -> dict[str, Path]:
    out = {}
    for p in PACKAGE.rglob("*.py"):
        parts = list(p.relative_to(PACKAGE.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


def _graph() -> dict[str, set[str]]:
    mods = _modules()

    def known(name: str) -> str:
        while name not in mods and "." in name:
            name = name.rsplit(".", 1)[0]
        return name

    graph: dict[str, set[str]] = defaultdict(set)
    for mod, path in mods.items():
        package = mod.split(".") if path.name == "__init__.py" else mod.split(".")[:-1]
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package[: len(package) - node.level + 1]
                    name = ".".join(base + ([node.module] if node.module else []))
                else:
                    name = node.module or ""
                if not name.startswith("aquastereo"):
                    continue
                subs = [f"{name}.{a.name}" for a in node.names if f"{name}.{a.name}" in mods]
                targets = subs if len(subs) == len(node.names) else [name, *subs]
            elif isinstance(node, ast.Import):
                targets = [a.name for a in node.names if a.name.startswith("aquastereo")]
            else:
                continue
            for t in targets:
                t = known(t)
                if t != mod:
                    graph[mod].add(t)
    return graph


def _part(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "(root)"


def test_every_part_of_the_package_has_a_floor():
    parts = {_part(m) for m in _modules()}
    assert parts <= set(FLOORS), f"parts without a floor: {sorted(parts - set(FLOORS))}"


def test_no_module_imports_a_floor_above_or_beside_its_own():
    bad = []
    for mod, targets in _graph().items():
        for t in targets:
            a, b = _part(mod), _part(t)
            if a != b and FLOORS[b] >= FLOORS[a]:
                bad.append(f"{mod} (floor {FLOORS[a]}) imports {t} (floor {FLOORS[b]})")
    assert not bad, "\n".join(sorted(bad))


def test_no_import_circle_between_files():
    graph = _graph()
    index, low, stack, on, circles = {}, {}, [], set(), []
    counter = [0]

    def visit(v):  # Tarjan's strongly connected components
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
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
                circles.append(sorted(comp))

    for v in _modules():
        if v not in index:
            visit(v)
    assert not circles, "\n".join(" <-> ".join(c) for c in circles)


def test_the_checker_sees_what_it_checks():
    """The graph holds known edges (a function-level import among them), so an empty result means
    something."""
    graph = _graph()
    assert "aquastereo.diffusion.settings" in graph["aquastereo.generate.config"]
    assert "aquastereo.diffusion.weights" in graph["aquastereo.generate.config"]  # imported inside a method
    assert "aquastereo.stereo.models.foreign" in graph["aquastereo.stereo.checkpoint"]  # imported inside a function
    assert "aquastereo.cli" not in {t for ts in graph.values() for t in ts}
