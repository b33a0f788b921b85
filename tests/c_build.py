"""Compile the tests' C programs and FMUs with the system compiler against fmpy's FMI 2.0
headers, and zip an FMU folder: shared by the vendor plant, the edge FMU and the C host."""

from __future__ import annotations

import shutil
import subprocess
import zipfile
from pathlib import Path

import fmpy

FMI_HEADERS = Path(fmpy.__file__).parent / "c-code"
#: warnings as errors, FMI callbacks' unused parameters allowed
WARNINGS = ("-Wall", "-Wextra", "-Werror", "-Wno-unused-parameter")


def compiler() -> str | None:
    """The system C compiler, or None."""
    return shutil.which("cc") or shutil.which("gcc")


def compile_c(source: Path, output: Path, *, shared: bool, flags=(), libs=()) -> Path:
    """``cc -O2`` `source` into `output` (a shared library with ``shared``); returns it.
    A compile error raises CalledProcessError with the compiler's message."""
    output.parent.mkdir(parents=True, exist_ok=True)
    kind = ["-shared", "-fPIC"] if shared else []
    command = [compiler(), *kind, "-O2", *WARNINGS, *flags, f"-I{FMI_HEADERS}", str(source)]
    subprocess.run([*command, "-o", str(output), *libs], check=True, capture_output=True, text=True)
    return output


def zip_fmu(folder: Path, fmu: Path) -> Path:
    """Zip the FMU folder's files (modelDescription.xml, binaries/, resources/) into `fmu`."""
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as zf:
        for path in sorted(folder.rglob("*")):
            if path.is_file():
                zf.write(path, path.relative_to(folder).as_posix())
    return fmu
