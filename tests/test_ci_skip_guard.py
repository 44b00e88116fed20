"""The CI skip guard of tests/conftest.py: pytest run in a subprocess on a small test folder
that holds a copy of our conftest.py, its own allow-list and tests that skip, with and without
CI set."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

CONFTEST = Path(__file__).with_name("conftest.py")

SKIPS = '''
import pytest

def test_runs():
    pass

def test_skips_itself():
    pytest.skip("the frobnicator is not installed")

@pytest.mark.skipif(True, reason="no flux capacitor on this machine")
def test_skipped_by_its_mark():
    pass

@pytest.mark.xfail(strict=True, raises=AssertionError, reason="a known limit")
def test_known_limit():
    assert False
'''
"""Two skips (one from inside the test, one from a mark) and an expected failure."""

IMPORT_SKIP = '''
import pytest

pytest.importorskip("dozer_drake_no_such_module")

def test_never_collected():
    pass
'''
"""A module skipped at collection, as a module-level importorskip does."""

PASSES = "def test_runs():\n    pass\n"


def _pytest(folder: Path, module: str, ci: bool, allowed: str = "",
            other: str = "") -> tuple[int, str]:
    """(exit status, output) of pytest on a folder with our conftest, the allow-list
    `allowed` and the test module (and another, test_other.py, if given)."""
    shutil.copy(CONFTEST, folder / "conftest.py")
    (folder / "ci_allowed_skips.txt").write_text(allowed)
    (folder / "pytest.ini").write_text("[pytest]\n")  # the folder is the rootdir
    (folder / "test_sample.py").write_text(module)
    if other:
        (folder / "test_other.py").write_text(other)
    environment = {key: value for key, value in os.environ.items() if key != "CI"}
    if ci:
        environment["CI"] = "true"
    run = subprocess.run([sys.executable, "-m", "pytest", "-q", "-rA", "-p", "no:cacheprovider",
                          str(folder)], cwd=folder, env=environment, capture_output=True,
                         text=True, timeout=300)
    return run.returncode, run.stdout + run.stderr


def test_without_ci_a_skip_is_a_skip(tmp_path):
    status, output = _pytest(tmp_path, SKIPS, ci=False)
    assert status == 0, output
    assert "1 passed, 2 skipped, 1 xfailed" in output


def test_in_ci_every_skip_fails_and_is_named_with_its_reason(tmp_path):
    status, output = _pytest(tmp_path, SKIPS, ci=True)
    assert status == pytest.ExitCode.TESTS_FAILED, output
    # The mark's skip happens at set-up (an error), the test's own in its call (a failure).
    assert "1 failed, 1 passed, 1 xfailed, 1 error" in output
    assert ("test_sample.py::test_skips_itself - skipped while CI is set: the frobnicator is "
            "not installed") in output
    assert ("test_sample.py::test_skipped_by_its_mark - skipped while CI is set: no flux "
            "capacitor on this machine") in output


def test_in_ci_an_allowed_skip_stays_a_skip(tmp_path):
    allowed = ("# comment lines and blank lines are ignored\n\n"
               "frobnicator | the frobnicator needs a GPU, which CI does not have\n"
               "flux capacitor | no CI machine has one\n")
    status, output = _pytest(tmp_path, SKIPS, ci=True, allowed=allowed)
    assert status == 0, output
    assert "1 passed, 2 skipped, 1 xfailed" in output
    # Only the listed reasons: the other skip still fails.
    status, output = _pytest(tmp_path, SKIPS, ci=True, allowed=allowed.splitlines()[2] + "\n")
    assert status == pytest.ExitCode.TESTS_FAILED, output
    assert "skipped while CI is set: no flux capacitor" in output
    assert "skipped while CI is set: the frobnicator" not in output


def test_in_ci_a_module_skipped_at_collection_fails(tmp_path):
    status, output = _pytest(tmp_path, IMPORT_SKIP, ci=False, other=PASSES)
    assert status == 0 and "1 passed, 1 skipped" in output, output
    status, output = _pytest(tmp_path, IMPORT_SKIP, ci=True, other=PASSES)
    # A collection error stops the session before any test runs, as an ImportError would.
    assert status == pytest.ExitCode.INTERRUPTED, output
    assert output.splitlines()[-1].startswith("1 error in")  # and no skip
    assert ("test_sample.py was skipped while CI is set: could not import "
            "'dozer_drake_no_such_module'") in output
    assert "test_sample.py:4) In CI every test runs" in output  # the importorskip's line


def test_an_allow_list_entry_without_its_why_is_a_usage_error(tmp_path):
    status, output = _pytest(tmp_path, SKIPS, ci=True, allowed="# why below\nfrobnicator |\n")
    assert status == pytest.ExitCode.USAGE_ERROR, output
    assert "ci_allowed_skips.txt:2: an entry is '<part of the skip reason> | <why" in output
    assert "got 'frobnicator |'" in output
