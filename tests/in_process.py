"""A script run in the test's own process, as ``subprocess.run`` would report it: for the
tests of what a script refuses or prints before any work, where a new interpreter would
spend its seconds importing torch again.  The script's ``SystemExit`` becomes the status
(a message: status 1 and the message on stderr, as Python does); any other exception
status 1 with its traceback on stderr."""

import io
import os
import runpy
import subprocess
import sys
import traceback
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run_script(script: str | Path, *argv: str) -> subprocess.CompletedProcess:
    """``python script *argv`` from the repository's root, in this process."""
    path = ROOT / script
    out, err = io.StringIO(), io.StringIO()
    saved_argv, saved_cwd = sys.argv, os.getcwd()
    sys.argv = [str(path), *argv]
    code = 0
    try:
        os.chdir(ROOT)
        with redirect_stdout(out), redirect_stderr(err):
            try:
                runpy.run_path(str(path), run_name="__main__")
            except SystemExit as exit_:
                if exit_.code is None or isinstance(exit_.code, int):
                    code = exit_.code or 0
                else:
                    print(exit_.code, file=sys.stderr)
                    code = 1
            except Exception:  # noqa: BLE001 (reported as the interpreter would)
                traceback.print_exc()
                code = 1
    finally:
        sys.argv = saved_argv
        os.chdir(saved_cwd)
    return subprocess.CompletedProcess([str(path), *argv], code, out.getvalue(), err.getvalue())
