"""The layering of pyproject.toml's import-linter contracts holds, and breaks where it should.

``lint-imports`` (import-linter, on grimp) finds a package's modules by walking its folder, and
the repository keeps ``hexapod_mjx.eval``, ``.envs``, ... in top-level folders that setuptools'
``package-dir`` maps under ``hexapod_mjx``. So the check runs on the installed layout: the
package's modules copied into a temporary folder as a wheel lays them out, read from
pyproject.toml's own ``packages`` and ``package-dir``; ``lint-imports`` runs there with the
repository's configuration.
"""

from __future__ import annotations

import os
import pathlib
import shutil
import subprocess
import sys

import pytest
import tomllib

ROOT = pathlib.Path(__file__).resolve().parent.parent
PYPROJECT = ROOT / "pyproject.toml"


def installed_layout(dst: pathlib.Path) -> pathlib.Path:
    """Copies every package's modules to where a wheel installs them, under `dst`."""
    setuptools = tomllib.loads(PYPROJECT.read_text())["tool"]["setuptools"]
    folders = setuptools["package-dir"]
    for package in setuptools["packages"]:
        source = ROOT / folders.get(package, package.replace(".", "/"))
        target = dst / package.replace(".", "/")
        target.mkdir(parents=True, exist_ok=True)
        for module in source.glob("*.py"):
            shutil.copy(module, target / module.name)
    return dst


def lint_imports(layout: pathlib.Path) -> subprocess.CompletedProcess:
    command = pathlib.Path(sys.executable).parent / "lint-imports"
    env = {**os.environ, "PYTHONPATH": str(layout)}
    return subprocess.run(
        [str(command), "--config", str(PYPROJECT), "--no-cache"],
        cwd=layout,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )


def plant(layout: pathlib.Path, module: str, line: str) -> None:
    path = layout / (module.replace(".", "/") + ".py")
    path.write_text(path.read_text() + f"\n{line}\n")


@pytest.fixture()
def layout(tmp_path):
    return installed_layout(tmp_path / "site")


def test_the_contracts_hold(layout):
    done = lint_imports(layout)
    assert done.returncode == 0, done.stdout[-3000:]
    assert "4 kept, 0 broken" in done.stdout
    # every package of the layout is analysed (the check would pass vacuously on a missing one)
    assert "Missing layer" not in done.stdout + done.stderr


def test_jax_in_a_runtime_module_breaks_the_runtime_contract(layout):
    plant(layout, "hexapod_mjx.runtime.loop", "import jax  # planted")
    done = lint_imports(layout)
    assert done.returncode == 1
    assert "hexapod_mjx.runtime is not allowed to import jax" in done.stdout
    assert "hexapod_mjx.runtime.loop -> jax" in done.stdout


def test_an_import_of_eval_into_the_controller_breaks_the_layers(layout):
    plant(layout, "hexapod_mjx.controllers.gait", "from hexapod_mjx.eval import metrics  # planted")
    done = lint_imports(layout)
    assert done.returncode == 1
    assert "hexapod_mjx.controllers.gait -> hexapod_mjx.eval.metrics" in done.stdout
