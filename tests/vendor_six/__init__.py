"""Build the vendor-style six-cylinder pythonfmu plant VendorSix.fmu (vendor_six.py)."""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

from pythonfmu.builder import FmuBuilder

HERE = Path(__file__).resolve().parent
MODELS = HERE.parent.parent / "models"
#: unequal cylinders: fuel gains, zero mean
GAINS = (1.05, 0.96, 1.04, 0.97, 0.94, 1.04)


def build_vendor_six(dest, gains=GAINS, load: float = 0.5, stiffness_factor: float = 1.0) -> Path:
    """Build VendorSix.fmu into ``dest`` (the models package and vendor_six.json bundled);
    ``stiffness_factor`` multiplies the crankshaft segment stiffnesses of its W6L32 shaft
    (as the scenario key engine.crankshaft_stiffness_factor does for the balancer's data)."""
    dest = Path(dest)
    stage = dest / "vendor_six.stage"
    shutil.rmtree(stage, ignore_errors=True)
    shutil.copytree(MODELS, stage / "models", ignore=shutil.ignore_patterns("__pycache__"))
    config = stage / "vendor_six.json"
    config.write_text(
        json.dumps(
            {
                "engine": "w6l32",
                "load": load,
                "gain": list(gains),
                "stiffness_factor": stiffness_factor,
            }
        )
    )
    path, modules = list(sys.path), set(sys.modules)
    try:  # pythonfmu's builder imports the script and extends sys.path: undo both
        fmu = FmuBuilder.build_FMU(
            HERE / "vendor_six.py", dest=dest, project_files=[stage / "models", config]
        )
    finally:
        sys.path[:] = path
        for name in set(sys.modules) - modules:
            if name == "vendor_six":
                del sys.modules[name]
    shutil.rmtree(stage)
    return Path(fmu)
