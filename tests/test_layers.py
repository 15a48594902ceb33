"""The layers import only downward: sim at the bottom, envs and hardware on it, optim on envs, the command
line on top. Checked on the source, lazy imports inside functions included, so no import is missed by
a code path that a test happens not to take."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("sim", "envs", "hardware", "optim", "fibersheet")
# What each package may import of the project's own packages (besides itself).
ALLOWED = {
    "sim": set(),
    "envs": {"sim"},
    "hardware": {"sim"},
    "optim": {"sim", "envs"},
    "fibersheet": {"sim", "envs", "hardware", "optim"},
}


def project_imports(path: Path, package: str) -> set[str]:
    """The project packages that a module imports, relative imports resolved (they stay in ``package``)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            found.add(package if node.level else node.module.split(".")[0])
    return found & set(PACKAGES)


@pytest.mark.parametrize("package", PACKAGES)
def test_a_layer_imports_only_the_layers_below(package):
    modules = sorted((ROOT / package).glob("*.py"))
    assert modules, f"no modules in {package}/"
    wrong = {f"{package}/{m.name}": sorted(project_imports(m, package) - ALLOWED[package] - {package})
             for m in modules}
    assert not {m: w for m, w in wrong.items() if w}, f"imports against the layering: {wrong}"
