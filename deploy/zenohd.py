"""The real Zenoh router, ``zenohd``: where it is, and how to build it.

``make zenohd`` runs ``python -m deploy.zenohd build``: ``cargo install zenohd --version
1.10.2 --locked`` into a cache folder outside the clone (``~/.cache/scoutmap/zenohd-1.10.2`` unless
``SCOUTMAP_ZENOHD_ROOT`` says otherwise), so every clone on the machine reuses one build.
``SCOUTMAP_ZENOHD`` names a binary to use instead.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

ZENOHD_VERSION = "1.10.2"
"""The router version: the same minor version as the eclipse-zenoh Python package."""
INSTALL_HINT = "zenohd is missing: run `make zenohd` (cargo install zenohd --version 1.10.2 --locked)"


class ZenohdUnavailable(RuntimeError):
    """No ``zenohd`` binary (the message says how to build one)."""


def install_root() -> Path:
    default = Path.home() / ".cache" / "scoutmap" / f"zenohd-{ZENOHD_VERSION}"
    return Path(os.environ.get("SCOUTMAP_ZENOHD_ROOT", default))


def find_zenohd() -> Path:
    """The ``zenohd`` binary to run: ``SCOUTMAP_ZENOHD``, else the cache build."""
    explicit = os.environ.get("SCOUTMAP_ZENOHD")
    candidate = Path(explicit) if explicit else install_root() / "bin" / "zenohd"
    if candidate.is_file() and os.access(candidate, os.X_OK):
        return candidate
    raise ZenohdUnavailable(INSTALL_HINT)


def build() -> Path:
    """Build (or reuse) the cached router; returns its path."""
    try:
        return find_zenohd()
    except ZenohdUnavailable:
        pass
    cargo = shutil.which("cargo") or str(Path.home() / ".cargo" / "bin" / "cargo")
    root = install_root()
    root.mkdir(parents=True, exist_ok=True)
    subprocess.run([cargo, "install", "zenohd", "--version", ZENOHD_VERSION, "--locked", "--root", str(root)],
                   check=True)
    return find_zenohd()


if __name__ == "__main__":
    if sys.argv[1:] != ["build"]:
        sys.exit("usage: python -m deploy.zenohd build")
    print(build())
