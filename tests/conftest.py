"""Shared fixtures of the dozer_drake test suite, and the CI skip guard.

The guard: with CI set in the environment (CI=true, as `bash .ci/run` sets it), a skipped
test fails the run unless its skip reason contains an entry of ci_allowed_skips.txt (next to
this file). CI installs everything the suite needs, so a skip there means a test silently
stopped running. A test's skip (a skip mark, `pytest.skip`, an `importorskip` inside the test)
becomes a failure of that test; a module's skip at collection (a module-level `importorskip`)
becomes a collection error, as an ImportError would be. Expected failures (xfail) are not
skips and are left alone.
"""

import os
from pathlib import Path

import pytest
from pydrake.systems.framework import DiagramBuilder

from dozer_drake.parameters import MachineParams
from dozer_drake.systems.plant import add_dozer_plant

ALLOWED_SKIPS_FILE = Path(__file__).with_name("ci_allowed_skips.txt")
_ALLOWED_SKIPS = pytest.StashKey[list]()
"""The allow-list's reasons while the guard is on (CI set), else None."""


@pytest.fixture
def params() -> MachineParams:
    return MachineParams()


@pytest.fixture(scope="module")
def plant():
    """The dozer MultibodyPlant as the diagram factory makes it (the builder is kept alive)."""
    builder = DiagramBuilder()
    mbp, _ = add_dozer_plant(builder)
    mbp._test_builder = builder  # keep the owning builder alive with the plant
    return mbp


def pytest_configure(config):
    config.addinivalue_line(
        "markers", "slow: full closed-loop scenario runs (a minute or two each); they run in CI, "
                   "deselect locally with -m 'not slow'")
    config.stash[_ALLOWED_SKIPS] = read_allowed_skips() if in_ci() else None


# --- The CI skip guard ----------------------------------------------------------------------

def in_ci() -> bool:
    """Whether CI is set in the environment (anything but empty, 0, false or no)."""
    return os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no")


def read_allowed_skips(path: Path = ALLOWED_SKIPS_FILE) -> list[str]:
    """The allow-list's entries, one a line: `<part of the skip reason> | <why it cannot run in
    CI>`; blank lines and lines starting with # are comments. No file: nothing is allowed."""
    if not path.exists():
        return []
    reasons = []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        # The line is stripped: a separator found has text on both sides.
        reason, separator, _ = line.partition(" | ")
        if not separator:
            raise pytest.UsageError(
                f"{path}:{number}: an entry is '<part of the skip reason> | <why it cannot run "
                f"in CI>'; got {line!r}")
        reasons.append(reason.strip())
    return reasons


class SkipInCi:
    """What the report of a skip that failed the run prints (pytest's short summary prints
    reprcrash.message)."""

    def __init__(self, nodeid: str, reason: str, path: str, lineno: int):
        self.text = (f"{nodeid} was skipped while CI is set: {reason}\n"
                     f"  ({path}:{lineno}) In CI every test runs: install what it needs "
                     f"(.ci/run, the [test] extra), or add its reason to "
                     f"{ALLOWED_SKIPS_FILE.name} with why it cannot run in CI.")
        self.reprcrash = type("Crash", (), {"message": f"skipped while CI is set: {reason}",
                                            "path": path, "lineno": lineno})()

    def toterminal(self, out) -> None:
        out.line(self.text)

    def __str__(self) -> str:
        return self.text


def _fail_forbidden_skip(config, report) -> None:
    """Turns a skip report into a failure while the guard is on, unless it is allowed."""
    allowed = config.stash.get(_ALLOWED_SKIPS, None)
    if allowed is None or not report.skipped or hasattr(report, "wasxfail"):
        return
    # A skip's longrepr is (path, lineno, "Skipped: <reason>"), at collection as in a test.
    path, lineno, message = (report.longrepr if isinstance(report.longrepr, tuple)
                             else (report.nodeid, -1, str(report.longrepr)))
    reason = str(message).removeprefix("Skipped: ")
    if not any(entry in reason for entry in allowed):
        report.longrepr = SkipInCi(report.nodeid, reason, str(path), lineno)
        report.outcome = "failed"


@pytest.hookimpl(hookwrapper=True, tryfirst=True)
def pytest_runtest_makereport(item, call):
    # The outermost wrapper: the report as the skipping plugin left it (an xfail has wasxfail).
    outcome = yield
    _fail_forbidden_skip(item.config, outcome.get_result())


@pytest.hookimpl(hookwrapper=True, tryfirst=True)
def pytest_make_collect_report(collector):
    outcome = yield
    _fail_forbidden_skip(collector.config, outcome.get_result())
