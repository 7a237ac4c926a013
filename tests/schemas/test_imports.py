"""schemas/ is imported by everyone: it must stay light and import nothing of the project."""

from __future__ import annotations

import json
import subprocess
import sys

FORBIDDEN = ("zenoh", "fastapi", "mujoco", "pinocchio", "sqlite3", "_sqlite3", "agent", "fusion_server", "sim_fleet")

PROBE = """
import importlib, json, pkgutil, sys
import schemas
names = sorted(m.name for m in pkgutil.iter_modules(schemas.__path__, "schemas."))
for name in names:
    importlib.import_module(name)
print(json.dumps({"modules": names, "loaded": sorted(sys.modules)}))
"""


def test_schemas_imports_nothing_heavy_and_nothing_of_the_project() -> None:
    out = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, check=True, timeout=120)
    result = json.loads(out.stdout)
    expected = {"schemas.cellstats", "schemas.codec", "schemas.errors", "schemas.geometry", "schemas.keys",
                "schemas.limits", "schemas.messages", "schemas.tile", "schemas.zenoh_config"}
    assert expected <= set(result["modules"])
    offenders = [m for m in result["loaded"] if m.split(".")[0] in FORBIDDEN]
    assert offenders == []
