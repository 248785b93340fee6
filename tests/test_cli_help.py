"""Every command-line tool's help: each option says what it does and its default, and `--help` imports none of the
heavy libraries (the answer comes at once; `bench/cli_help.py` times it)."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

CLIS = ["demo.run", "demo.record", "demo.calibrate", "sim.drop", "sim.drop_stats", "perception.dataset",
        "perception.train", "perception.evaluate", "perception.finetune", "perception.ensemble",
        "perception.models.b6", "perception.robustness", "perception.lockbox", "perception.oracle_probe"]
SUBCOMMANDS = {"perception.dataset": ["generate", "stats", "verify", "import-authors"], "perception.models.b6": [],
               "demo.calibrate": ["sync", "hand-eye"], "perception.lockbox": ["status", "generate", "score"]}
BENCHES = ["sim_throughput", "dataset_throughput", "inference", "training", "episode", "soak", "cli_help",
           "torque_residual", "self_collision"]
HEAVY = ("torch", "pybullet", "pinocchio", "numba", "sklearn", "scipy.signal", "matplotlib", "cv2")

_PROBE = '''
import runpy, sys
sys.argv = [{name!r}] + {args!r}
try:
    runpy.{runner}({target!r}, run_name="__main__")
except SystemExit as exc:
    code = exc.code
print("EXIT", code)
print("HEAVY", ",".join(sorted(m for m in {heavy!r} if m in sys.modules)))
'''


def _help(target: str, args: list[str], bench: bool = False) -> subprocess.CompletedProcess:
    code = _PROBE.format(name=target, args=args, runner="run_path" if bench else "run_module",
                         target=str(ROOT / "bench" / f"{target}.py") if bench else target, heavy=HEAVY)
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)


def _check(run: subprocess.CompletedProcess, what: str) -> None:
    lines = run.stdout.splitlines()
    assert "EXIT 0" in lines, (what, run.stderr[-2000:])
    assert lines[-1] == "HEAVY ", f"{what}: --help imported {lines[-1][6:]}"
    # every optional argument's help line ends with its default (argparse prints "-h, --help" without one)
    body = run.stdout.split("options:")[-1]
    entries = [e for e in body.split("\n  -")[1:] if not e.startswith("h, --help")]
    for entry in entries:
        flat = " ".join(entry.split())
        assert "default" in flat.lower(), f"{what}: option -{flat[:60]} gives no default"


@pytest.mark.parametrize("cli", CLIS)
def test_cli_help_is_light_and_gives_every_default(cli):
    _check(_help(cli, ["--help"]), cli)
    for sub in SUBCOMMANDS.get(cli, []):
        _check(_help(cli, [sub, "--help"]), f"{cli} {sub}")


@pytest.mark.parametrize("bench", BENCHES)
def test_bench_help_gives_every_default_and_a_whole_description(bench):
    run = _help(bench, ["--help"], bench=True)
    _check(run, f"bench/{bench}.py")
    description = run.stdout.split("\n\n")[1]
    assert " ".join(description.split()).endswith((".", ")")), f"bench/{bench}.py: description cut: {description!r}"


def test_the_readme_lists_every_subcommand():
    readme = (ROOT / "README.md").read_text()
    for sub in SUBCOMMANDS["perception.dataset"]:
        assert f"python -m perception.dataset {sub}" in readme, sub
