"""Build the plant, encoder and balancer FMUs for one engine: reproducible, cached by content.

``python -m fmus.build --out DIR [--engine NAME_OR_PATH] [--slots S] [--cache-dir DIR]``

Each FMU is built with pythonfmu from its adapter script in fmus/ and carries in its
resources/ the build's own package ``powerbalance_<key>`` (the `models` package with
models/data and the `fmus` adapters, imports rewritten to that name, `bundle_sources`),
a slave module ``<ModelIdentifier>_<key>.py`` that imports only from it, and
`powerbalance_build.json` (engine, event slots): two builds, or another maker's Python
FMU bundling a package named `models`, never share a module in one process. It needs
only a Python with numpy and scipy. The port count is fixed here: ``u[1]..u[N]`` follow
the engine's cylinders and the encoder/balancer event slots follow ``slots``.

Its linux64 binary is our loader (fmus/fmi2_shim.c, compiled here with the system C
compiler against fmpy's FMI 2.0 headers and this Python's headers) in front of
pythonfmu's library: it loads libpython when the host has none, checks the GUID, gives
log messages a category and '%'-safe text, returns fmi2Error for recoverable misuse and
makes the process exit cleanly (docs/hosts.md).

Reproducible: the archive is rewritten with sorted entries and fixed timestamps, the
model description has no generation date and its GUID is derived from the content key.
Cached: the key is a SHA-256 of every bundled source file, this build script, the
pythonfmu version, the Python the loader is built for and the build choices; FMUs for a
known key are reused from the cache folder (default ``~/.cache/powerbalance/fmus/<key>``)
and rebuilt when any source changes.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import re
import shutil
import sys
import tempfile
import uuid
import zipfile
from contextlib import contextmanager
from pathlib import Path

import pythonfmu
from pythonfmu.builder import FmuBuilder

from fmus.adapter import BUILD_CONFIG_FILE
from fmus.bundle import package_name, slave_script, write_package
from fmus.loader import SHIM_SOURCE, compile_loader, inner_library, python_runtime
from fmus.ports import DEFAULT_SLOTS
from models.engine_data import DEFAULT_ENGINE, list_engines, load_engine
from models.errors import ModelError
from models.plant import Plant, nominal_injection_and_gain

ADAPTERS = ("PowerBalancePlant", "PowerBalanceEncoders", "PowerBalanceBalancer")
FMUS_DIR = Path(__file__).resolve().parent
MODELS_DIR = FMUS_DIR.parent / "models"
BUNDLED_FMUS_FILES = ("__init__.py", "adapter.py", "ports.py", *(f"{n}.py" for n in ADAPTERS))
ZIP_DATE = (1980, 1, 1, 0, 0, 0)
DEFAULT_LOAD = 0.5  # section 5 of the paper


def default_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/powerbalance/fmus`` (``~/.cache/powerbalance/fmus``)."""
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "powerbalance" / "fmus"


def bundle_sources() -> list[tuple[str, Path]]:
    """(name in the bundled package, path) of the sources the FMUs carry: `models` with its
    data and the adapters of `fmus`."""
    files = [
        (f"models/{p.relative_to(MODELS_DIR).as_posix()}", p)
        for p in sorted(MODELS_DIR.rglob("*"))
        if p.is_file() and "__pycache__" not in p.parts and p.suffix != ".pyc"
    ]
    return files + [(f"fmus/{n}", FMUS_DIR / n) for n in BUNDLED_FMUS_FILES]


def _source_files() -> list[tuple[str, Path]]:
    """(name, path) of every file bundled into or shaping the FMUs."""
    files = bundle_sources()
    for name in ("build.py", "bundle.py", "loader.py"):
        files.append((name, FMUS_DIR / name))
    files.append((SHIM_SOURCE.name, SHIM_SOURCE))
    return files


def build_choices(
    engine: str | Path = DEFAULT_ENGINE, slots: int = DEFAULT_SLOTS, load: float = DEFAULT_LOAD
):
    """The validated build choices and the engine file to bundle (None for a shipped engine)."""
    if not (isinstance(slots, int) and not isinstance(slots, bool) and 1 <= slots <= 1000):
        raise ModelError(f"slots: must be an integer in [1, 1000], got {slots!r}")
    if not (isinstance(load, (int, float)) and 0.0 < load <= 1.1):
        raise ModelError(f"load: must be a fraction of rated power in (0, 1.1], got {load!r}")
    data = load_engine(engine)  # validates the engine before anything is built
    choices = {"engine": str(engine), "n_cyl": data.n_cyl, "slots": slots, "load": float(load)}
    if str(engine) in list_engines():
        return choices, None
    path = Path(engine).resolve()
    choices["engine"] = f"engine_{path.name}"
    return choices, path


def start_values(choices: dict, engine_file: Path | None) -> dict:
    """The build config: the choices plus start values at the build load.

    ``u_nominal_s``: the plant's (and the balancer's initial) injections with ideal
    injectors; ``a_J_per_s`` = k W_comb: the balancer's diagonal sensitivity, the
    true-work sensitivity of an ideal injector (k delivery rate [kg/s], W_comb
    indicated work per kg of fuel [J/kg]).
    """
    data = load_engine(engine_file or choices["engine"])
    u_nominal_s, a_J_per_s = nominal_injection_and_gain(data, Plant(data, choices["load"]).tables)
    return {**choices, "u_nominal_s": u_nominal_s.tolist(), "a_J_per_s": a_J_per_s}


def content_key(config: dict, engine_file: Path | None) -> str:
    """SHA-256 of the sources, the pythonfmu version and the build choices."""
    h = hashlib.sha256()
    h.update(f"pythonfmu {pythonfmu.__version__}\n".encode())
    h.update(json.dumps(python_runtime(), sort_keys=True).encode())
    h.update(json.dumps(config, sort_keys=True).encode())
    items = _source_files() + ([("engine", engine_file)] if engine_file else [])
    for name, path in items:
        data = path.read_bytes()
        h.update(f"\n{name} {len(data)}\n".encode())
        h.update(data)
    return h.hexdigest()


@contextmanager
def _import_state_kept(stage: Path, package: str):
    """pythonfmu's builder imports the script and the bundled package from the staging
    folder `stage` and extends sys.path; undo both so that building leaves the calling
    process as it was (and no module points into a folder deleted after the build)."""
    path, modules = list(sys.path), set(sys.modules)
    try:
        yield
    finally:
        sys.path[:] = path
        for name in set(sys.modules) - modules:
            file = getattr(sys.modules[name], "__file__", None) or ""
            if file.startswith(str(stage)) or name.split(".")[0] == package:
                del sys.modules[name]


def _normalise(raw: Path, dest: Path, guid: str, name: str, loader: Path) -> None:
    """Rewrite a pythonfmu archive: sorted entries, fixed dates and modes, fixed GUID, and
    our loader as the linux64 binary with pythonfmu's library beside it."""
    with zipfile.ZipFile(raw) as z:
        entries = {i.filename: z.read(i) for i in z.infolist() if not i.is_dir()}
    binary = f"binaries/linux64/{name}.so"
    entries[f"binaries/linux64/{inner_library(name)}"] = entries.pop(binary)
    entries[binary] = loader.read_bytes()
    md = entries["modelDescription.xml"].decode("utf-8")
    md, n = re.subn(r'guid="[^"]*"', f'guid="{guid}"', md, count=1)
    if n != 1:
        raise RuntimeError(f"{raw}: modelDescription.xml has no guid attribute")
    entries["modelDescription.xml"] = md.encode("utf-8")
    with zipfile.ZipFile(dest, "w") as z:
        for name in sorted(entries):
            info = zipfile.ZipInfo(name, date_time=ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            z.writestr(info, entries[name])


def _build_one(name: str, config: dict, engine_file: Path | None, key: str, work: Path, dest: Path):
    package = package_name(key)
    stage = work / f"{package}.{name}"
    modules = write_package(stage, package, bundle_sources(), key)
    script = stage / f"{name}_{key[:16]}.py"
    script.write_text(slave_script(name, package, modules), encoding="utf-8")
    config_text = json.dumps(config, indent=1, sort_keys=True) + "\n"
    (stage / BUILD_CONFIG_FILE).write_text(config_text, encoding="utf-8")
    project = [stage / package, stage / BUILD_CONFIG_FILE]
    if engine_file is not None:
        shutil.copyfile(engine_file, stage / config["engine"])
        project.append(stage / config["engine"])
    raw_dir = work / f"{name}.raw"
    with _import_state_kept(stage, package):
        raw = FmuBuilder.build_FMU(
            script,
            dest=raw_dir,
            project_files=project,
            canGetAndSetFMUstate=True,
            canHandleVariableCommunicationStepSize=True,
        )
    guid = str(uuid.UUID(hashlib.sha256(f"{key}/{name}".encode()).hexdigest()[:32]))
    loader = compile_loader(name, guid, work / f"{name}.loader.so")
    _normalise(Path(raw), dest / f"{name}.fmu", guid, name, loader)


def build_fmus(
    out_dir: str | Path | None = None,
    engine: str | Path = DEFAULT_ENGINE,
    slots: int = DEFAULT_SLOTS,
    cache_dir: str | Path | None = None,
    load: float = DEFAULT_LOAD,
) -> dict[str, Path]:
    """Build (or take from the cache) the three FMUs for `engine`; returns name -> .fmu path.

    Parameters
    ----------
    out_dir : folder to copy the FMUs into; None returns the paths in the cache.
    engine : shipped engine name or path of an engine TOML file (bundled into the FMUs).
    slots : event slots per encoder channel and communication step.
    cache_dir : cache folder; default `default_cache_dir()`.
    load : load of the start values (the plant's `load` parameter and the injections).
    """
    choices, engine_file = build_choices(engine, slots, load)
    key = content_key(choices, engine_file)
    cache = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    folder = cache / key[:20]
    if not all((folder / f"{n}.fmu").is_file() for n in ADAPTERS):
        cache.mkdir(parents=True, exist_ok=True)
        config = start_values(choices, engine_file)
        with tempfile.TemporaryDirectory(prefix=f"{key[:20]}.", dir=cache) as tmp:
            tmp = Path(tmp)
            done = tmp / "fmus"
            done.mkdir()
            for name in ADAPTERS:
                _build_one(name, config, engine_file, key, tmp, done)
            try:
                os.replace(done, folder)
            except OSError:
                if not folder.is_dir():  # a concurrent build that won the race is fine
                    raise
    paths = {n: folder / f"{n}.fmu" for n in ADAPTERS}
    if out_dir is None:
        return paths
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for p in paths.values():
        shutil.copyfile(p, out / p.name)
    return {n: out / p.name for n, p in paths.items()}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m fmus.build", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("--out", required=True, help="folder for the .fmu files")
    parser.add_argument(
        "--engine",
        default=DEFAULT_ENGINE,
        help=f"shipped engine ({', '.join(list_engines())}) or engine TOML path",
    )
    parser.add_argument(
        "--slots", type=int, default=DEFAULT_SLOTS, help="event slots per channel and step"
    )
    parser.add_argument("--load", type=float, default=DEFAULT_LOAD, help="load of the start values")
    parser.add_argument(
        "--cache-dir", default=None, help=f"cache folder (default {default_cache_dir()})"
    )
    args = parser.parse_args(argv)
    try:
        paths = build_fmus(args.out, args.engine, args.slots, args.cache_dir, args.load)
    except ModelError as exc:
        parser.exit(2, f"error: {exc}\n")
    for p in paths.values():
        print(p)
    return 0


if __name__ == "__main__":
    sys.exit(main())
