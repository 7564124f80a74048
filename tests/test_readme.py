"""The README's library example runs as written and gives the main job's figures."""

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def readme_block(marker: str, language: str = "python") -> str:
    """The fenced block that follows ``<!-- marker -->`` in the README."""
    text = (ROOT / "README.md").read_text()
    match = re.search(rf"<!-- {marker} -->\n```{language}\n(.*?)```", text, re.S)
    assert match, f"the README's {marker} block is missing"
    return match.group(1)


def _example() -> str:
    return readme_block("library-example")


def test_the_readme_library_example_is_short():
    assert len(_example().strip().splitlines()) <= 20


@pytest.mark.timeout(900)  # the main job and the example: about 2 min here
def test_the_readme_library_example_reproduces_the_main_job(tmp_path):
    main = subprocess.run(
        [sys.executable, str(ROOT / "train/evaluator_control.py"), "--map", "wall",
         "--critic", "nnc-antq-walls", "--dream", "5", "--trials", "500",
         "--logdir", "runs/main", "--summary-json", "main.json"],
        cwd=tmp_path, capture_output=True, text=True,
    )  # fmt: skip
    assert main.returncode == 0, main.stderr[-3000:]
    script = _example() + "\nimport json\njson.dump(result.summary(), open('example.json', 'w'))\n"
    (tmp_path / "example.py").write_text(script)
    example = subprocess.run(
        [sys.executable, "example.py"], cwd=tmp_path, capture_output=True, text=True
    )
    assert example.returncode == 0, example.stderr[-3000:]
    job = json.loads((tmp_path / "main.json").read_text())
    mine = json.loads((tmp_path / "example.json").read_text())
    for key in ("success_rate", "path_ratio", "mean_final_distance", "reachable_fraction"):
        assert mine[key] == job[key], key
