"""The one direction of dependence (DESIGN.md): no lower layer imports a higher one, and a planner
never imports a model (it sees only an objective or a recurrent function)."""

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "recede"

# What each layer may import from recede (root-level private utilities are open to every layer).
ALLOWED = {
    "envs": set(),
    "data": set(),
    "models": {"envs", "data"},
    "objectives": {"models"},
    "planners": set(),  # only an objective (a callable) or a recurrent function: no model, no objective
    "control": {"models", "objectives", "planners"},
    "algos": {"envs", "data", "models", "objectives", "planners", "control"},
    # many runs: schedules run directories of recede train (beside cli, which alone reads sweep files)
    "sweep": {"envs", "data", "models", "objectives", "planners", "control", "algos"},
    "cli": {"envs", "data", "models", "objectives", "planners", "control", "algos", "sweep"},
}


def _recede_imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    found = set()
    for node in ast.walk(tree):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module]
        for name in names:
            parts = name.split(".")
            if parts[0] == "recede" and len(parts) > 1 and not parts[1].startswith("_"):
                found.add(parts[1])
            elif parts[0] == "recede" and len(parts) == 1:
                found.add("<package>")
    return found


@pytest.mark.parametrize("layer", sorted(ALLOWED))
def test_layer_imports_only_lower_layers(layer):
    files = sorted((SRC / layer).rglob("*.py"))
    assert files, f"layer {layer} has no modules"
    for path in files:
        imported = _recede_imports(path) - {layer}
        bad = imported - ALLOWED[layer]
        assert not bad, (f"{path.relative_to(SRC)} imports {sorted(bad)}; "
                         f"{layer} may import only {sorted(ALLOWED[layer])}")


def test_private_utilities_import_no_layer():
    for path in sorted(SRC.glob("_*.py")):
        if path.name in ("__init__.py", "__main__.py"):  # the package and its entry point sit above every layer
            continue
        imported = _recede_imports(path)
        assert not imported, f"{path.name} imports {sorted(imported)}: root utilities must stay below every layer"


_CONFIG_READERS = {"click", "argparse", "tomllib", "tomli", "yaml", "configparser"}


def test_only_cli_parses_arguments_or_reads_config_files():
    for path in sorted(SRC.rglob("*.py")):
        if path.relative_to(SRC).parts[0] == "cli":
            continue
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                     [node.module] if isinstance(node, ast.ImportFrom) and node.module else [])
            bad = {n.split(".")[0] for n in names} & _CONFIG_READERS
            assert not bad, f"{path.relative_to(SRC)} imports {sorted(bad)}: only cli/ parses arguments or config files"
