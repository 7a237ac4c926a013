"""The repository stands on its own as an installed package.

- every third-party module the four packages import (at module level or inside functions; ``if
  TYPE_CHECKING:`` blocks aside) comes from a distribution named in ``[project.dependencies]``, so a plain
  ``pip install scoutmap`` runs every program (the test extra is for tests only);
- (slow) a fresh venv, no system site-packages, ``pip install .`` non-editable from a copy of the
  repository; from a folder outside it, ``fusion-server`` serves the dashboard (package data, found
  through importlib.resources) and a tiny ``sim-fleet demo`` runs to the end.
"""

from __future__ import annotations

import ast
import os
import re
import shutil
import socket
import subprocess
import sys
import time
import tomllib
import venv
from collections.abc import Iterator
from importlib import metadata
from pathlib import Path

import httpx
import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("schemas", "agent", "fusion_server", "sim_fleet")
PROJECT_TOP_LEVEL = {*PACKAGES, "scoutmap_web"}
COPY_IGNORE = shutil.ignore_patterns(".git", ".venv", "__pycache__", "*.egg-info", "build", "dist", ".*_cache",
                                     ".hypothesis", "runs", "out", "test-artifacts", "*.sqlite*")
APP_TITLE = "ScoutMap · operator dashboard"


# ---- declared dependencies ------------------------------------------------------------------------

def _is_type_checking(node: ast.If) -> bool:
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _absolute_imports(tree: ast.AST) -> Iterator[str]:
    """Top-level names of absolute imports anywhere in ``tree`` except ``if TYPE_CHECKING:`` bodies."""
    for node in ast.iter_child_nodes(tree):
        if isinstance(node, ast.If) and _is_type_checking(node):
            for child in node.orelse:
                yield from _absolute_imports(ast.Module(body=[child], type_ignores=[]))
            continue
        if isinstance(node, ast.Import):
            yield from (alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.module.split(".")[0]
        yield from _absolute_imports(node)


def third_party_imports() -> dict[str, set[str]]:
    """``top-level module -> files importing it`` for modules neither stdlib nor the project's."""
    out: dict[str, set[str]] = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            for name in _absolute_imports(ast.parse(path.read_text(), filename=str(path))):
                if name not in sys.stdlib_module_names and name not in PROJECT_TOP_LEVEL and name != "__future__":
                    out.setdefault(name, set()).add(str(path.relative_to(ROOT)))
    return out


def _normalise(dist: str) -> str:
    return re.sub(r"[-_.]+", "-", dist).lower()


def declared_dependencies() -> set[str]:
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    return {_normalise(re.split(r"[<>=!~;\[ ]", dep, maxsplit=1)[0]) for dep in deps}


def _shipping(module: str, declared: set[str]) -> set[str]:
    """Declared distributions whose files hold ``module`` (cmeel wheels such as ``pin`` install their
    modules under ``cmeel.prefix/``, which packages_distributions() does not map)."""
    names = (f"{module}/__init__.py", f"{module}.py")
    return {dist for dist in declared
            if any(str(f).endswith(names) for f in (metadata.distribution(dist).files or []))}


def test_every_third_party_import_is_a_declared_runtime_dependency() -> None:
    providers = metadata.packages_distributions()
    declared = declared_dependencies()
    imports = third_party_imports()
    assert "httpx" in imports and "numpy" in imports  # the walk sees module-level and in-function imports
    problems = []
    for module, files in sorted(imports.items()):
        dists = {_normalise(d) for d in providers.get(module, [])} or _shipping(module, declared)
        if not dists:
            problems.append(f"{module}: not installed (imported by {', '.join(sorted(files))})")
        elif not dists & declared:
            problems.append(f"{module} (from {', '.join(sorted(dists))}) is not in [project.dependencies] "
                            f"(imported by {', '.join(sorted(files))})")
    assert not problems, "\n".join(problems)


def test_the_walk_skips_type_checking_blocks() -> None:
    tree = ast.parse("import a\nif TYPE_CHECKING:\n    import b\nelse:\n    import c\n"
                     "def f():\n    from d.e import g\n")
    assert sorted(_absolute_imports(tree)) == ["a", "c", "d"]


# ---- a non-editable install in a fresh venv -----------------------------------------------------------

def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The bin/ folder of a fresh venv holding a plain ``pip install`` of a copy of the repository."""
    base = tmp_path_factory.mktemp("pkg")
    src = base / "src"
    shutil.copytree(ROOT, src, ignore=COPY_IGNORE)
    venv.create(base / "venv", with_pip=True, system_site_packages=False)
    bin_dir = base / "venv" / "bin"
    env = {"PATH": f"{bin_dir}:/usr/bin:/bin", "HOME": os.environ.get("HOME", str(base)),
           "PIP_DISABLE_PIP_VERSION_CHECK": "1"}
    proc = subprocess.run([str(bin_dir / "python"), "-m", "pip", "install", "-q", str(src)], env=env,
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    shutil.rmtree(src)  # the installed package must not need its source tree
    return bin_dir


def _env(bin_dir: Path) -> dict[str, str]:
    return {"PATH": f"{bin_dir}:/usr/bin:/bin", "HOME": str(bin_dir.parent), "COLUMNS": "160"}


@pytest.mark.slow
def test_installed_fusion_server_serves_the_dashboard(installed: Path, tmp_path: Path) -> None:
    where = subprocess.run([str(installed / "python"), "-c", "import fusion_server, scoutmap_web; "
                            "print(fusion_server.__file__); print(scoutmap_web.__file__)"],
                           cwd=tmp_path, env=_env(installed), capture_output=True, text=True, check=True)
    assert all("site-packages" in line for line in where.stdout.splitlines()), where.stdout
    http, zport = _free_port(), _free_port()
    cmd = [str(installed / "fusion-server"), "--http", f"127.0.0.1:{http}", "--db", str(tmp_path / "f.sqlite"),
           "--listen", f"tcp/127.0.0.1:{zport}"]
    proc = subprocess.Popen(cmd, cwd=tmp_path, env=_env(installed), stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        base = f"http://127.0.0.1:{http}"
        page = _get_when_up(f"{base}/", proc)
        assert page.status_code == 200 and "text/html" in page.headers["content-type"]
        assert f"<title>{APP_TITLE}</title>" in page.text and 'type="module" src="app.js"' in page.text
        script = httpx.get(f"{base}/app.js", timeout=5.0)
        assert script.status_code == 200 and "javascript" in script.headers["content-type"]
        assert "import " in script.text
        assert httpx.get(f"{base}/js/api.js", timeout=5.0).status_code == 200
    finally:
        proc.terminate()
        out, _ = proc.communicate(timeout=30)
    assert proc.returncode in (0, -15), out.decode()[-3000:]


def _get_when_up(url: str, proc: subprocess.Popen[bytes], timeout_s: float = 60.0) -> httpx.Response:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            out = proc.stdout.read().decode() if proc.stdout else ""
            raise AssertionError(f"fusion-server exited with {proc.returncode}: {out[-3000:]}")
        try:
            return httpx.get(url, timeout=2.0)
        except httpx.HTTPError:
            time.sleep(0.2)
    raise AssertionError(f"fusion-server did not answer {url} within {timeout_s} s")


@pytest.mark.slow
def test_installed_sim_fleet_demo_runs(installed: Path, tmp_path: Path) -> None:
    http, zport = _free_port(), _free_port()
    out = tmp_path / "demo"
    cmd = [str(installed / "sim-fleet"), "demo", "--scouts", "1", "--duration", "3", "--http", f"127.0.0.1:{http}",
           "--listen", f"tcp/127.0.0.1:{zport}", "--mission", "pkg-test", "--out", str(out), "--exit-when-done"]
    proc = subprocess.run(cmd, cwd=tmp_path, env=_env(installed), capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "route comparison" in proc.stdout and "direct" in proc.stdout
    assert (out / "scoutmap.sqlite").exists()
