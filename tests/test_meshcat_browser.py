"""The Meshcat recording as a user sees it: Debian's headless chromium opens the meshcat.html
that `run_to_folder` writes, at two moments of the animation (meshcat.html#t=SECONDS, see
visualization.SEEK_SCRIPT), and pixel checks on the screenshots find the machine moving and
the blade edge's (red) and desired (green) paths in view."""

import shutil
import subprocess

import numpy as np
import pytest
from matplotlib.colors import rgb_to_hsv
from matplotlib.image import imread

from dozer_drake.analysis.outputs import run_to_folder
from dozer_drake.loading import load_scenario

CHROMIUM = shutil.which("chromium")
pytestmark = pytest.mark.skipif(
    CHROMIUM is None, reason="Debian's chromium is not installed (bash .ci/run installs it): "
    "the Meshcat recording cannot be opened in a browser")

DURATION_S = 3.0
MOMENTS_S = (0.3, 2.7)
"""The machine drives at 1 m/s in `trench`: 2.4 m between the two screenshots."""


def screenshot(html, moment_s: float, out_png, profile_dir):
    """Chromium's screenshot of html paused at moment_s (software WebGL, no GPU)."""
    subprocess.run(
        [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--use-gl=swiftshader",
         "--enable-unsafe-swiftshader", "--disable-background-networking",
         f"--user-data-dir={profile_dir}", "--window-size=1200,800",
         "--virtual-time-budget=2000", f"--screenshot={out_png}",
         f"{html.resolve().as_uri()}#t={moment_s}"],
        check=True, capture_output=True, timeout=120)
    return imread(str(out_png))[..., :3]


def masks(image: np.ndarray) -> dict[str, np.ndarray]:
    """Pixels of the machine's yellow paint, the red edge path and the green desired path, by
    hue (degrees), saturation and value: the lights brighten the paint near the origin, and the
    ground's browns (hue near 30 degrees) and beiges (saturation below 0.4) stay out."""
    hsv = rgb_to_hsv(np.clip(image, 0.0, 1.0))
    hue, saturation, value = 360.0 * hsv[..., 0], hsv[..., 1], hsv[..., 2]
    vivid = (saturation > 0.5) & (value > 0.35)
    return {"yellow": (hue > 42) & (hue < 62) & (saturation > 0.4) & (value > 0.5),
            "red": vivid & ((hue < 15) | (hue > 345)),
            "green": vivid & (hue > 90) & (hue < 150)}


@pytest.fixture(scope="module")
def screenshots(tmp_path_factory):
    folder = tmp_path_factory.mktemp("browser")
    scenario = load_scenario("trench", overrides={"duration_s": DURATION_S})
    run = run_to_folder(scenario, folder / "run", use_meshcat=True)
    html = run.out_dir / "meshcat.html"
    return [masks(screenshot(html, t, folder / f"t{t}.png", folder / f"profile{t}"))
            for t in MOMENTS_S]


def test_the_machine_moves_forward_between_the_two_moments(screenshots):
    early, late = screenshots
    columns = [np.nonzero(shot["yellow"])[1] for shot in screenshots]
    assert all(len(c) > 5000 for c in columns), [len(c) for c in columns]
    # The camera looks from -y: world +x is to the right. 2.4 m is well over 60 px.
    assert np.mean(columns[1]) - np.mean(columns[0]) > 60
    assert not np.array_equal(early["yellow"], late["yellow"])


def test_the_edge_and_desired_paths_are_in_view(screenshots):
    for shot in screenshots:
        assert shot["red"].sum() > 150, shot["red"].sum()
        assert shot["green"].sum() > 150, shot["green"].sum()
        # The paths run along the cut in front of the ground, at the same image rows.
        red_rows, green_rows = np.nonzero(shot["red"])[0], np.nonzero(shot["green"])[0]
        assert abs(np.median(red_rows) - np.median(green_rows)) < 20
