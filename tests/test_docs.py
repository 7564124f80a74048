"""The documentation cannot rot: the site builds strictly, every Python block of the README
and of the guide runs, and every command of a shell block names a script and options that
exist."""

import dataclasses
import re
import runpy
import shlex
import subprocess
import sys
from functools import cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
BLOCK = re.compile(
    r"(?:<!-- (?P<marker>[\w-]+) -->\n)?```(?P<language>\w*)\n(?P<code>.*?)```", re.S
)

# blocks that a test of their own runs and whose output it checks (marker: file, test)
RUN_BY = {
    "library-example": (
        "tests/test_readme.py",
        "test_the_readme_library_example_is_the_main_jobs_pipeline_made_smaller",
    ),
    "tipping-example": (
        "tests/torchfuzzy/test_fll.py",
        "test_the_tipping_example_prints_what_the_guide_says",
    ),
    "anfis-table-recipe": (
        "tests/torchfuzzy/test_sklearn.py",
        "test_the_readme_recipe_for_anfis_on_a_table_is_within_ten_per_cent_of_ridge",
    ),
    "tsk-rules-example": (
        "tests/torchfuzzy/test_sklearn.py",
        "test_the_readme_rules_example_prints_named_rules_that_read_back",
    ),
}


def blocks(page: Path) -> list[dict]:
    return [m.groupdict() for m in BLOCK.finditer(page.read_text())]


def doc_block(marker: str, language: str = "python") -> str:
    """The fenced block that follows ``<!-- marker -->`` in the README or the guide (a
    block shown on two pages, the README's quick start and its guide page, is the same
    block twice, checked once)."""
    found = {
        b["code"]
        for page in PAGES
        for b in blocks(page)
        if b["marker"] == marker and b["language"] == language
    }
    assert len(found) == 1, f"{len(found)} different blocks marked {marker!r}"
    return found.pop()


def _name(page: Path) -> str:
    return str(page.relative_to(ROOT))


@pytest.mark.parametrize("marker", sorted(RUN_BY))
def test_a_block_left_to_its_own_test_is_run_by_it(marker):
    path, name = RUN_BY[marker]
    source = (ROOT / path).read_text()
    assert f"def {name}(" in source and f'"{marker}"' in source
    doc_block(marker)  # the block is still there, once


def test_the_guide_has_its_pages():
    guide = [p for p in PAGES if "docs" in p.parts]
    assert len(guide) >= 8
    nav = (ROOT / "mkdocs.yml").read_text()
    for page in guide:  # every page is in the site's navigation
        assert str(page.relative_to(ROOT / "docs")) in nav, page


@pytest.mark.timeout(600)
@pytest.mark.parametrize(
    "page", [p for p in PAGES if any(b["language"] == "python" for b in blocks(p))], ids=_name
)
def test_every_python_block_of_a_page_runs(page, tmp_path):
    """A page's blocks run in order in one interpreter (a later block may use an earlier
    one's names), in an empty folder, as a reader would paste them."""
    code = [
        b["code"] for b in blocks(page) if b["language"] == "python" and b["marker"] not in RUN_BY
    ]
    if not code:
        return  # every block of this page is run, and checked, by its own test
    script = tmp_path / "page.py"
    script.write_text("\n".join(code))
    run = subprocess.run(
        [sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True,
        env={"PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg", "PATH": "/usr/bin:/bin",
             "HOME": str(tmp_path), "TORCHFUZZY_CACHE": str(tmp_path / "cache")},
    )  # fmt: skip
    assert run.returncode == 0, f"{_name(page)}:\n{run.stderr[-3000:]}"


@cache
def _options(script: str) -> str:
    """What a script accepts: its ``Args`` dataclass's options for a ``train/`` script (read
    in this process: its ``--help`` would import torch again, seconds a script), its
    ``--help`` text otherwise."""
    namespace = runpy.run_path(str(ROOT / script), run_name="docs_check")
    if dataclasses.is_dataclass(namespace.get("Args")):
        names = [f.name.replace("_", "-") for f in dataclasses.fields(namespace["Args"])]
        return " ".join(f"--{n} --no-{n}" for n in names)
    run = subprocess.run(
        [sys.executable, script, "--help"], cwd=ROOT, capture_output=True, text=True
    )
    assert run.returncode == 0, f"{script} --help failed:\n{run.stderr[-2000:]}"
    return run.stdout


def _commands(page: Path) -> list[list[str]]:
    lines = []
    for b in blocks(page):
        if b["language"] != "bash":
            continue
        for line in b["code"].replace("\\\n", " ").splitlines():  # continued lines joined
            line = line.split("  #")[0].split(" # ")[0].strip()
            if line and not line.startswith("#"):
                lines.append(shlex.split(line.replace("<", "").replace(">", "")))
    return lines


@pytest.mark.parametrize(
    "page", [p for p in PAGES if any(b["language"] == "bash" for b in blocks(p))], ids=_name
)
def test_every_shell_command_names_a_script_and_options_that_exist(page):
    for words in _commands(page):
        scripts = [w for w in words if w.endswith((".py", ".sh")) and "/" in w]
        assert scripts or words[0] in ("python", "pip", "tensorboard", "mkdocs"), words
        for script in scripts:
            assert (ROOT / script).is_file(), f"{_name(page)}: no {script}"
            if script.endswith(".py"):  # its options come after it (torchrun's before)
                after = words[words.index(script) + 1 :]
                known = _options(script)
                for flag in {w.split("=")[0] for w in after if w.startswith("--")}:
                    assert flag in known, f"{_name(page)}: {script} has no {flag}"


@pytest.mark.timeout(600)
def test_the_site_builds_strictly(tmp_path):
    run = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path)],
        cwd=ROOT, capture_output=True, text=True,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr[-5000:]
    assert (tmp_path / "index.html").is_file()
    assert (tmp_path / "reference" / "sklearn" / "index.html").is_file()
