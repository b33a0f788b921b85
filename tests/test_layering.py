"""The one-way data flow models <- fmus <- orchestrator, checked on the source imports."""

import ast
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
STDLIB = set(sys.stdlib_module_names)

ALLOWED = {
    "models": {"models", "numpy", "scipy"},
    # fmpy: only fmus.loader, at build time, for the FMI 2.0 headers its C loader is built with
    "fmus": {"models", "fmus", "pythonfmu", "numpy", "fmpy"},
    "orchestrator": {
        "orchestrator",
        "models",
        "fmus",
        "fmpy",
        "libcosimpy",
        "numpy",
        "scipy",
        "matplotlib",
        "tqdm",
        "dask",
        "distributed",
        "pyarrow",
    },
}


def _imports(path: Path):
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name.split(".")[0]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.lineno, node.module.split(".")[0]


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_package_imports_only_what_its_layer_allows(package):
    bad = []
    for path in sorted((ROOT / package).rglob("*.py")):
        for lineno, top in _imports(path):
            if top not in STDLIB and top not in ALLOWED[package]:
                bad.append(f"{path.relative_to(ROOT)}:{lineno} imports {top}")
    assert not bad, "layering violated:\n" + "\n".join(bad)


def test_the_generic_master_knows_no_engine_and_no_fmu_tool():
    """orchestrator.cosim imports neither models nor fmus nor the engine application."""
    bad = []
    for path in sorted((ROOT / "orchestrator" / "cosim").rglob("*.py")):
        for lineno, name in _imported_modules(path):
            top = name.split(".")[0]
            inside = name == "orchestrator.cosim" or name.startswith("orchestrator.cosim.")
            if top in ("models", "fmus") or (top == "orchestrator" and not inside):
                bad.append(f"{path.relative_to(ROOT)}:{lineno} imports {name}")
    assert not bad, "the generic master must stay generic:\n" + "\n".join(bad)


def _imported_modules(path: Path):
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.lineno, node.module


def test_orchestrator_uses_fmus_only_for_the_build():
    """The build, the port names and the exit guard of pythonfmu binaries (which the
    application's pythonfmu hook applies to every Python FMU the master loads)."""
    bad = []
    for path in sorted((ROOT / "orchestrator").rglob("*.py")):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("fmus"):
                if node.module not in ("fmus.build", "fmus.ports", "fmus.exit_guard"):
                    bad.append(f"{path.relative_to(ROOT)}:{node.lineno} imports {node.module}")
    assert not bad, "\n".join(bad)


#: "about 400 lines" (issue 16): one job per module of the engine application.
MAX_LINES = 410


def test_engine_application_modules_stay_small():
    """Every module of orchestrator/ (the engine application; not the generic master in
    orchestrator/cosim/) stays within about 400 lines."""
    long = {
        path.name: n
        for path in sorted((ROOT / "orchestrator").glob("*.py"))
        if (n := len(path.read_text(encoding="utf-8").splitlines())) > MAX_LINES
    }
    assert not long, f"modules over {MAX_LINES} lines: {long}"
