"""The README's library example runs as written and gives the main job's figures."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.test_docs import doc_block

ROOT = Path(__file__).resolve().parents[1]


def _example() -> str:
    return doc_block("library-example")


def test_the_readme_library_example_is_short():
    assert len(_example().strip().splitlines()) <= 20


def _main_job_and_example(tmp_path: Path, options: list[str], example: str) -> tuple[dict, dict]:
    """The main job's script with ``options`` and ``example`` after it (on its exploration),
    each in ``tmp_path``: their summaries."""
    main = subprocess.run(
        [sys.executable, str(ROOT / "train/evaluator_control.py"), "--map", "wall",
         "--critic", "nnc-antq-walls", *options, "--logdir", "runs/main", "--summary-json",
         "main.json"],
        cwd=tmp_path, capture_output=True, text=True,
    )  # fmt: skip
    assert main.returncode == 0, main.stderr[-3000:]
    script = example + "\nimport json\njson.dump(result.summary(), open('example.json', 'w'))\n"
    (tmp_path / "example.py").write_text(script)
    run = subprocess.run(
        [sys.executable, "example.py"], cwd=tmp_path, capture_output=True, text=True
    )
    assert run.returncode == 0, run.stderr[-3000:]
    job = json.loads((tmp_path / "main.json").read_text())
    return job, json.loads((tmp_path / "example.json").read_text())


FIGURES = ("success_rate", "path_ratio", "mean_final_distance", "reachable_fraction")


@pytest.mark.slow  # the main job twice over: about 5 min here
@pytest.mark.timeout(900)
def test_the_readme_library_example_reproduces_the_main_job(tmp_path):
    job, mine = _main_job_and_example(tmp_path, ["--dream", "5", "--trials", "500"], _example())
    for key in FIGURES:
        assert mine[key] == job[key], key


def test_the_readme_library_example_is_the_main_jobs_pipeline_made_smaller(tmp_path):
    """CI's form of the test above: the example with one round of 100 dreams and 60 trials
    against the script with the same (on an exploration of 60 starts), to the last digit."""
    example = _example()
    for full, small in (
        ("dream=5)", "dream=1, dream_arms=100)"),
        ("controller.act, 500, 50", "controller.act, 60, 50"),
    ):
        assert example.count(full) == 1, f"the README example no longer says {full!r}"
        example = example.replace(full, small)
    options = ["--dream", "1", "--dream-arms", "100", "--trials", "60", "--starts", "60"]
    job, mine = _main_job_and_example(tmp_path, options, example)
    assert job["trials"] == 60 and job["paths"] <= 60
    for key in FIGURES:
        assert mine[key] == job[key], key
