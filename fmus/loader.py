"""The FMUs' linux64 binary: our loader (fmus/fmi2_shim.c) compiled for this Python.

The loader forwards the FMI 2.0 functions to pythonfmu's library, shipped beside it as
``<ModelIdentifier>_pythonfmu.so`` (what it adds is described in fmi2_shim.c). It is
compiled per FMU (the GUID is built in) with the system C compiler against fmpy's FMI 2.0
headers and this interpreter's Python.h; it does not link libpython, it loads it at run
time when the host has no Python.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import fmpy

from models.errors import ModelError

SHIM_SOURCE = Path(__file__).resolve().parent / "fmi2_shim.c"
FMI_HEADERS = Path(fmpy.__file__).parent / "c-code"


def inner_library(model_identifier: str) -> str:
    """File name of pythonfmu's library in binaries/linux64 (beside the loader)."""
    return f"{model_identifier}_pythonfmu.so"


def python_runtime() -> dict[str, str]:
    """The Python the loader starts in a host without one: this interpreter's executable,
    version ("3.11."), shared library (path, "" if there is none) and its soname."""
    version = f"{sys.version_info.major}.{sys.version_info.minor}"
    soname = sysconfig.get_config_var("INSTSONAME") or f"libpython{version}.so.1.0"
    libdir = sysconfig.get_config_var("LIBDIR") or ""
    path = Path(libdir) / soname
    return {
        "executable": sys.executable,
        "version": f"{version}.",
        "libpython": str(path) if libdir and path.is_file() else "",
        "soname": soname,
    }


def _c_string(value: str) -> str:
    """A C string literal for a -D definition (the value is passed without a shell)."""
    return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'


def compile_loader(model_identifier: str, guid: str, dest: Path) -> Path:
    """Compile the loader for the FMU `model_identifier` with `guid` to ``dest``.

    Raises ModelError naming what is missing (a C compiler, Python.h) or the compiler's
    message."""
    compiler = shutil.which("cc") or shutil.which("gcc")
    if compiler is None:
        raise ModelError(
            "C compiler: none found (cc or gcc); fmus.build compiles the FMUs' loader "
            f"{SHIM_SOURCE.name} with it; install gcc"
        )
    include = Path(sysconfig.get_paths()["include"])
    if not (include / "Python.h").is_file():
        raise ModelError(
            f"Python.h: not in {include}; install the Python development headers "
            f"(e.g. python{sys.version_info.major}.{sys.version_info.minor}-dev)"
        )
    runtime = python_runtime()
    defines = {
        "PB_GUID": guid,
        "PB_INNER": inner_library(model_identifier),
        "PB_LIBPYTHON": runtime["libpython"],
        "PB_LIBPYTHON_SONAME": runtime["soname"],
        "PB_PYTHON": runtime["executable"],
        "PB_PY_VERSION": runtime["version"],
    }
    command = [
        compiler,
        "-shared",
        "-fPIC",
        "-O2",
        "-fvisibility=hidden",
        "-Wall",
        "-Wextra",
        "-Werror",
        "-Wno-unused-parameter",
        f"-I{FMI_HEADERS}",
        f"-I{include}",
        *(f"-D{k}={_c_string(v)}" for k, v in defines.items()),
        str(SHIM_SOURCE),
        "-o",
        str(dest),
        "-ldl",
        "-lpthread",
    ]
    run = subprocess.run(command, capture_output=True, text=True)
    if run.returncode != 0:
        raise ModelError(f"{SHIM_SOURCE.name}: the C compiler failed: {run.stderr.strip()}")
    return dest
