"""The layout's import rules, checked in fresh interpreters: perception, recovery, devices and rig import with the
simulator blocked, so a real robot runs them without PyBullet; sim imports neither perception nor recovery."""
from __future__ import annotations

import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

_BLOCKER = '''
import importlib.abc, sys
BLOCKED = set({blocked!r})
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ImportError(f"{{name}} is blocked in this test")
sys.meta_path.insert(0, Block())
import importlib
for module in {modules!r}:
    importlib.import_module(module)
loaded = sorted({{m.split(".")[0] for m in sys.modules}} & BLOCKED)
print(",".join(loaded))
'''


def _modules(*packages: str) -> list[str]:
    out = []
    for pkg in packages:
        out.append(pkg)
        out += [m.name for m in pkgutil.walk_packages([str(ROOT / pkg.replace(".", "/"))], prefix=f"{pkg}.")]
    return sorted(m for m in out if not m.endswith("__main__"))


def _import_with_blocked(modules: list[str], blocked: set[str]) -> subprocess.CompletedProcess:
    code = _BLOCKER.format(blocked=sorted(blocked), modules=modules)
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=300)


@pytest.mark.parametrize("packages", [("perception",), ("recovery",), ("devices", "rig", "robots")])
def test_imports_with_the_simulator_blocked(packages):
    modules = _modules(*packages)
    assert len(modules) > 1
    run = _import_with_blocked(modules, {"sim", "pybullet", "datagen"})
    assert run.returncode == 0, run.stderr[-3000:]
    assert run.stdout.strip() == ""


def test_the_simulator_imports_neither_perception_nor_recovery():
    run = _import_with_blocked(_modules("sim"), {"perception", "recovery", "demo", "datagen"})
    assert run.returncode == 0, run.stderr[-3000:]
    assert run.stdout.strip() == ""
