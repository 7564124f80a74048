"""What a user of the package gets: whole --help texts, the data files in the wheel, the
licence and the type-hint marker."""

import ast
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from tests.in_process import run_script

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = sorted(p for p in (ROOT / "train").glob("*.py") if "parse(Args" in p.read_text())


def test_every_script_is_covered():
    assert len(SCRIPTS) >= 10


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.stem)
def test_help_shows_the_whole_description_and_the_choices(script, monkeypatch):
    monkeypatch.setenv("COLUMNS", "80")  # the width a piped --help gets
    run = run_script(script, "--help")
    assert run.returncode == 0, run.stderr[-2000:]
    doc = ast.get_docstring(ast.parse(script.read_text()), clean=False)
    last = [line.strip() for line in doc.strip().splitlines() if line.strip()][-1]
    assert last in run.stdout  # the description is not cut after its first line
    assert "{auto,eager,compiled}" in run.stdout or "--sim-backend" not in run.stdout


@pytest.mark.timeout(600)
def test_the_wheel_ships_the_data_the_licence_and_py_typed(tmp_path):
    # built from a copy: setuptools writes build/ and *.egg-info into the tree it builds
    source = tmp_path / "source"
    shutil.copytree(ROOT, source, ignore=shutil.ignore_patterns(
        ".git", ".venv", "runs", "build", "dist", "*.egg-info", "__pycache__", ".*_cache",
        ".hypothesis"))  # fmt: skip
    build = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-w",
         str(tmp_path), str(source)],
        capture_output=True, text=True,
    )  # fmt: skip
    assert build.returncode == 0, build.stderr[-3000:]
    (wheel,) = tmp_path.glob("*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    for name in ("mackey_glass.trn", "mackey_glass.chk", "published_model.json"):
        assert f"torchfuzzy/data/jang/{name}" in names
    assert "torchfuzzy/py.typed" in names
    assert "arm_env/world/maps/wall.txt" in names
    assert any(n.endswith(".dist-info/licenses/LICENSE") for n in names)
    # load_jang_file finds a bundled file by name from the installed package, anywhere
    target = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(target)
    code = (
        "import sys; sys.path.insert(0, sys.argv[1]); import torchfuzzy.datasets as d; "
        "x, y = d.load_jang_file('mackey_glass.trn'); assert d.__file__.startswith(sys.argv[1]); "
        "print(tuple(x.shape), tuple(y.shape))"
    )
    run = subprocess.run(
        [sys.executable, "-c", code, str(target)], capture_output=True, text=True, cwd=tmp_path
    )
    assert run.returncode == 0, run.stderr[-2000:]
    assert run.stdout.strip() == "(500, 4) (500, 1)"


def test_the_library_imports_and_runs_without_the_train_extra():
    # tensorboard, Pillow and matplotlib hidden: the layers, the simulator and the harness
    # still import and run; what needs them names the extra
    code = """
import importlib.abc, sys
class Hide(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name.split(".")[0] in ("tensorboard", "PIL", "matplotlib"):
            raise ImportError(f"{name} hidden")
sys.meta_path.insert(0, Hide())
import torch, torchfuzzy, arm_env
from torchfuzzy import ANFIS, FIS
from torchfuzzy.fis import JOINT_CONTROL_RULES
from arm_env import ArmSim
x = torch.rand(8, 2)
ANFIS(2, 2, 1).initialize(x)(x)
FIS.from_text(JOINT_CONTROL_RULES)(torch.rand(4, 3))
ArmSim("wall").sample_free(4, torch.Generator().manual_seed(0))
for module in ("experiment_tools.experiment", "arm_env.pictures.render"):
    try:
        __import__(module)
    except ImportError as error:
        assert "torchfuzzy-control[train]" in str(error), error
    else:
        raise AssertionError(module + " imported without its extra")
print("ok")
"""
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert run.returncode == 0, run.stderr[-3000:]
    assert run.stdout.strip() == "ok"
