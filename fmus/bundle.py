"""The build's own package inside an FMU: the bundled sources under a name unique to the build.

pythonfmu puts every FMU's resources/ first on sys.path and imports the FMU's slave module
by name; sys.modules is one per process. Bundled as the generic top-level packages
`models` and `fmus`, the code of the first FMU loaded would run every later one (another
build, or another maker's FMU with a package named `models`). So the build places them
in a package named after the content key (`package_name`), with every import of `models`
and `fmus` rewritten to it (`rewrite_imports`, on the syntax tree and checked against it),
and a slave module (`slave_script`) that imports only from that package. Same name,
same content: the three FMUs of one build share the package.
"""

from __future__ import annotations

import ast
import shutil
from pathlib import Path

#: top-level packages of this project that the FMUs bundle
ROOTS = ("models", "fmus")


def package_name(key: str) -> str:
    """Name of the bundled package for the content key `key` (a hex SHA-256)."""
    return f"powerbalance_{key[:16]}"


def _renamed(name: str, package: str) -> str:
    return f"{package}.{name}" if name.split(".")[0] in ROOTS else name


class _Prefix(ast.NodeTransformer):
    """The rewrite on the syntax tree: absolute imports of ROOTS moved under `package`."""

    def __init__(self, package: str):
        self.package = package

    def visit_ImportFrom(self, node):
        if node.level == 0 and node.module:
            node.module = _renamed(node.module, self.package)
        return node

    def visit_Import(self, node):
        for alias in node.names:
            alias.name = _renamed(alias.name, self.package)
        return node


def rewrite_imports(source: str, package: str, filename: str = "<source>") -> str:
    """`source` with every import of `models...` / `fmus...` taken from ``package`` instead.

    Each import statement is replaced in the text by its rewritten form (line numbers
    kept); the result must parse to the tree `_Prefix` makes of the original, or this
    raises. ``import models.x`` without ``as`` is refused (it binds the name `models`).
    """
    tree = ast.parse(source, filename)
    edits = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            roots = [a for a in node.names if a.name.split(".")[0] in ROOTS]
            bare = [a.name for a in roots if a.asname is None]
            if bare:
                raise ValueError(
                    f"{filename}:{node.lineno}: `import {bare[0]}` binds the top-level name "
                    f"{bare[0].split('.')[0]!r}; write `from {bare[0]} import ...` or use `as`"
                )
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            roots = [node] if node.module.split(".")[0] in ROOTS else []
        else:
            continue
        if roots:
            edits.append(node)
    data = source.encode("utf-8")  # ast offsets are UTF-8 byte offsets
    starts = [0]
    for line in data.splitlines(keepends=True):
        starts.append(starts[-1] + len(line))
    for node in sorted(edits, key=lambda n: (n.lineno, n.col_offset), reverse=True):
        new = _Prefix(package).visit(ast.parse(ast.unparse(node)).body[0])
        text = ast.unparse(new) + "\n" * (node.end_lineno - node.lineno)
        a = starts[node.lineno - 1] + node.col_offset
        b = starts[node.end_lineno - 1] + node.end_col_offset
        data = data[:a] + text.encode("utf-8") + data[b:]
    result = data.decode("utf-8")
    expected = ast.dump(_Prefix(package).visit(ast.parse(source, filename)))
    if ast.dump(ast.parse(result, filename)) != expected:
        raise ValueError(f"{filename}: import rewrite does not match its syntax tree")
    return result


def write_package(dest: Path, package: str, files: list[tuple[str, Path]], key: str) -> list[str]:
    """Write the package ``dest/package`` from (relative name, path) pairs whose names start
    with a ROOTS folder; .py files are rewritten, other files copied. Returns the names
    of its modules (dotted, under `package`)."""
    root = dest / package
    root.mkdir(parents=True)
    (root / "__init__.py").write_text(
        f'"""powerbalance FMU code, build {key} (written by fmus.build)."""\n', encoding="utf-8"
    )
    modules = []
    for name, path in files:
        target = root / name
        target.parent.mkdir(parents=True, exist_ok=True)
        if path.suffix == ".py":
            source = path.read_text(encoding="utf-8")
            target.write_text(rewrite_imports(source, package, name), encoding="utf-8")
            parts = Path(name).with_suffix("").parts
            modules.append(".".join((package, *parts[: -1 if parts[-1] == "__init__" else None])))
        else:
            shutil.copyfile(path, target)
    return sorted(modules)


def slave_script(model_identifier: str, package: str, modules: list[str]) -> str:
    """Text of the FMU's slave module: checks numpy and scipy, imports the whole package
    once (a later instance of the same build in this process then never reads code from
    an earlier one's, maybe deleted, resources folder; data come from each instance's own
    resources) and the adapter class.

    pythonfmu 0.7.0 runs this text again at every fmi2Instantiate (in the namespace of the
    module it imported the first time) and then releases one reference to that namespace
    it does not own (a Py_DECREF of PyModule_GetDict's borrowed result): the text takes one
    per run, else the namespace is freed after the first instance and the next
    fmi2Instantiate in the process fails or crashes."""
    return f'''"""pythonfmu's slave module of {model_identifier}: imports only from {package}.

Written by fmus.build (fmus/bundle.py); see `fmus.bundle.slave_script`.
"""

import ctypes

ctypes.pythonapi.Py_IncRef(ctypes.py_object(globals()))  # released by pythonfmu's findClass

try:
    import numpy
    import scipy
except ImportError as exc:
    import sys

    raise ImportError(
        f"{model_identifier} needs numpy and scipy in the Python that runs it "
        f"(executable {{sys.executable!r}}, prefix {{sys.prefix!r}}): {{exc}}. Start the host "
        "with POWERBALANCE_PYTHON set to the python executable of an environment that "
        "has them (or PYTHONPATH to its site-packages)"
    ) from None

import importlib

for _module in {modules!r}:
    importlib.import_module(_module)

from {package}.fmus.{model_identifier} import {model_identifier}
'''
