"""Checks of an FMU archive from an untrusted source (a vendor plant, `powerbalance
validate`) before fmpy or libcosim unpack or load it: entry names that would leave the
unpack folder (absolute, ``..``, backslashes, drive letters) and a platform binary that
this process cannot load (not ELF, another word size or machine)."""

from __future__ import annotations

import platform
import re
import zipfile
from pathlib import Path

import fmpy

#: ELF e_machine of the machines fmpy has binaries for (fmpy.platform).
_ELF_MACHINE = {"x86_64": 62, "AMD64": 62, "aarch64": 183, "arm64": 183, "i686": 3, "i386": 3}


def entry_problems(names: list[str]) -> list[str]:
    """Archive entries whose names are not plain relative paths."""
    problems = []
    for name in names:
        parts = name.split("/")
        if (
            name.startswith("/")
            or "\\" in name
            or ".." in parts
            or re.match(r"[A-Za-z]:", name)
            or any(ord(c) < 32 for c in name)
        ):
            problems.append(f"archive entry {name!r}: not a plain relative path")
    return problems[:5]


def binary_problems(data: bytes, name: str) -> list[str]:
    """Why the shared library `data` (entry `name`) cannot load here ([] if it can)."""
    if not fmpy.platform.startswith("linux"):
        return []  # ELF only; fmpy reports the others when it loads them
    if data[:4] != b"\x7fELF":
        return [f"{name}: not an ELF shared library"]
    want_class = 2 if fmpy.platform.endswith("64") else 1
    if data[4] != want_class:
        return [f"{name}: a {32 * data[4]}-bit library; this is {fmpy.platform}"]
    machine = int.from_bytes(data[18:20], "little" if data[5] == 1 else "big")
    expected = _ELF_MACHINE.get(platform.machine())
    if expected is not None and machine != expected:
        return [f"{name}: built for ELF machine {machine}, not this {platform.machine()}"]
    return []


def archive_problems(path: str | Path) -> list[str]:
    """Entry names and the platform binaries of the FMU archive `path` ([] if fine or if
    it is no zip archive, which the model-description reader reports)."""
    try:
        with zipfile.ZipFile(path) as zf:
            names = zf.namelist()
            problems = entry_problems(names)
            prefix = f"binaries/{fmpy.platform}/"
            for name in names:
                if name.startswith(prefix) and name.endswith(fmpy.sharedLibraryExtension):
                    with zf.open(name) as f:
                        problems += binary_problems(f.read(64), name)
    except (OSError, zipfile.BadZipFile, ValueError, NotImplementedError) as exc:
        return [f"cannot read the archive: {exc}"] if zipfile.is_zipfile(path) else []
    return problems
