"""The package's layers (neudon_core/__init__.py draws them): no module imports a package above its own;
packages of one layer that must stay apart (training / meshing / evaluation, demo / bench) never import each
other. Function-local imports count: they are imports all the same."""

from __future__ import annotations

import ast

from helpers import REPO

CORE = REPO / "neudon_core"
LAYERS = [
    {"errors", "atomic", "jsonfile", "progress", "memory", "device", "presets", "runs", "raycast", "__init__"},
    {"scene", "fields", "method", "optim"},
    {"render", "checkpoint", "synthetic", "sfm"},
    {"train", "mesh", "evaluate"},
    {"report"},
    {"pipeline"},
    {"demo", "bench"},
]
APART = {frozenset(p) for p in (("demo", "bench"), ("mesh", "train"), ("evaluate", "train"))}
KNOWN: set[tuple[str, str]] = set()  # crossings still to move (none since the run config moved below training)


def layer_of(pkg: str) -> int:
    return next(i for i, names in enumerate(LAYERS) if pkg in names)


def package_imports(root=CORE) -> dict[tuple[str, str], list[str]]:
    """(importing top-level package, imported top-level package) -> the files where it happens."""
    found: dict[tuple[str, str], list[str]] = {}
    for f in root.rglob("*.py"):
        rel = f.relative_to(root)
        src = rel.parts[0][:-3] if len(rel.parts) == 1 else rel.parts[0]
        mod_parts = ["neudon_core", *rel.with_suffix("").parts]
        if mod_parts[-1] == "__init__":
            mod_parts = mod_parts[:-1]
        pkg_parts = mod_parts if f.name == "__init__.py" else mod_parts[:-1]
        for node in ast.walk(ast.parse(f.read_text())):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = pkg_parts[: len(pkg_parts) - node.level + 1] if node.level else []
                mod = ".".join([*base, node.module] if node.module else base)
                targets = [mod] if node.module else [f"{mod}.{a.name}" for a in node.names]
            for t in targets:
                parts = t.split(".")
                if parts[0] != "neudon_core" or len(parts) < 2:
                    continue
                dst = parts[1]
                if dst != src:
                    found.setdefault((src, dst), []).append(str(rel))
    return found


def test_every_package_has_a_layer():
    pkgs = {p.name for p in CORE.iterdir() if p.is_dir() and (p / "__init__.py").exists()}
    mods = {p.stem for p in CORE.glob("*.py")}
    missing = sorted(n for n in pkgs | mods if not any(n in layer for layer in LAYERS))
    assert not missing, f"give these a layer in tests/project/test_layers.py: {missing}"


def test_no_upward_imports():
    edges = package_imports()
    upward = {e for e in edges if layer_of(e[1]) > layer_of(e[0]) or frozenset(e) in APART}
    new = {e: edges[e] for e in upward - KNOWN}
    assert not new, f"imports from a lower layer into a higher one: {new}"
    assert upward == KNOWN, f"no longer upward, remove from KNOWN: {KNOWN - upward}"


def test_the_check_sees_an_upward_import(tmp_path):
    """The walker itself: a function-local relative import from fields into train is found."""
    import shutil

    fake = tmp_path / "neudon_core"
    shutil.copytree(CORE, fake, ignore=shutil.ignore_patterns("__pycache__"))
    assert ("fields", "train") not in package_imports(fake)
    (fake / "fields" / "leak.py").write_text("def f():\n    from ..train.trainer import fit\n    return fit\n")
    assert package_imports(fake)[("fields", "train")] == ["fields/leak.py"]
