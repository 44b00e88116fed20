"""Meshcat helpers (the ground as cut, world-frame paths, offline HTML recordings) and diagram
rendering.

Everything drawn here lives under ANNOTATIONS, apart from the MeshcatVisualizer's own tree, so
that the visualizer's reset at initialisation leaves it alone. The model's x-z plane is the
world's; y is across the machine (the blade spans y in [-1.95, 1.95] m). The camera looks from
-y, so the ground ends in a section face on that side and the paths are drawn in front of it,
as meshes (WebGL draws every line 1 px wide).
"""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import numpy as np
from pydrake.geometry import Meshcat, MeshcatParams, Rgba
from pydrake.systems.framework import Diagram

from dozer_drake.analysis.ground_profile import PROFILE_STEP_M, ground_as_cut, original_ground_m
from dozer_drake.scenario import Scenario
from dozer_drake.simulation import SimulationResult

ANNOTATIONS = "/annotations"
GROUND_SURFACE_RGBA = Rgba(0.80, 0.68, 0.52, 1.0)
GROUND_SECTION_RGBA = Rgba(0.62, 0.48, 0.34, 1.0)
EDGE_PATH_RGBA = Rgba(1.0, 0.08, 0.08, 1.0)
BODY_PATH_RGBA = Rgba(0.15, 0.35, 1.0, 1.0)
DESIRED_PATH_RGBA = Rgba(0.1, 0.9, 0.2, 1.0)
FILL_LIGHT_INTENSITY = 3.0
"""Meshcat's default is 0.4 pi: the faces towards the camera look nearly black under it."""

# Across the machine (y), from the far side to the camera's (the camera looks from -y, see
# `look_from_the_side`): the ground, cut off in a section face just outside the blade (which
# spans y in [-1.95, 1.95] m), then the paths in front of it, the nearest drawn narrowest so that
# each stays visible where they coincide (a tracking error of a few mm).
GROUND_Y_RANGE_M = (-2.0, 3.0)
"""y of the ground's section face (camera side) and of its far end."""
GROUND_DEPTH_M = 0.6
"""Depth of the ground's section face below the lowest point of the ground (m)."""
BODY_PATH_Y_M, BODY_PATH_WIDTH_M = -2.05, 0.04
DESIRED_PATH_Y_M, DESIRED_PATH_WIDTH_M = -2.10, 0.14
"""The desired edge path: a band wider than the actual path, which runs across it in front."""
EDGE_PATH_Y_M, EDGE_PATH_WIDTH_M = -2.15, 0.05
MAX_PATH_POINTS = 400
"""Paths are decimated to at most this many points (one mesh each)."""


def start_meshcat(port: int | None = None) -> Meshcat:
    """A Meshcat server on localhost (no network access needed); its URL is `web_url()`."""
    return Meshcat(MeshcatParams(port=port)) if port is not None else Meshcat()


def travel_x_range(scenario: Scenario, margin_m: float = 5.0) -> tuple[float, float]:
    """World x the machine covers over the scenario (body origin from the knots plus speed),
    widened by margin_m at both ends so that the blade (3.15 m ahead) stays above ground."""
    motion = scenario.body_motion
    travel = motion.speed_m_s * np.array([0.0, scenario.duration_s])
    xs = np.concatenate([np.asarray(motion.x_m) + travel[0], np.asarray(motion.x_m) + travel[1]])
    return float(np.min(xs) - margin_m), float(np.max(xs) + margin_m)


def look_from_the_side(meshcat: Meshcat, x_range: tuple[float, float]) -> None:
    """Places the camera on the machine's right side (-y), looking across the travel, as close
    to the ground's section as shows all of x_range in a 3:2 window (Meshcat's vertical field
    of view is 75 degrees: 2 tan(37.5) 1.5 = 2.3 m of width per metre of distance), but never
    closer than 8 m, which shows the whole machine."""
    x_mid = 0.5 * (x_range[0] + x_range[1])
    distance = float(np.clip((x_range[1] - x_range[0]) / 2.3, 8.0, 20.0))
    meshcat.SetCameraPose(camera_in_world=[x_mid, GROUND_Y_RANGE_M[0] - distance, 0.25 * distance],
                          target_in_world=[x_mid, 0.0, 0.5])


def light_from_the_camera(meshcat: Meshcat) -> None:
    """Brightens Meshcat's fill light, a directional light from the camera's side (-x, -y),
    which lights the faces towards the camera (the ground's section, the paths, the machine's
    side) wherever the machine is: Meshcat's point lights reach 10 m around the origin only."""
    meshcat.SetProperty("/Lights/FillLight/<object>", "intensity", FILL_LIGHT_INTENSITY)


def ribbon_mesh(xz_points: np.ndarray, y_m: float, width_m: float,
                max_points: int = MAX_PATH_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """A flat strip of width_m centred on a world-frame path (N x 2 rows of [x, z]) in the
    plane y = y_m, facing the camera: (vertices 3 x 2M, faces 3 x (2M - 2)), the path decimated
    to M <= max_points points. WebGL draws lines 1 px wide whatever their width; a strip keeps
    its width in metres."""
    xz = np.asarray(xz_points, dtype=float)
    if xz.ndim != 2 or xz.shape[1] != 2:
        raise ValueError(f"xz_points must be N x 2 rows of [x, z], got shape {xz.shape}")
    stride = max(1, int(np.ceil(len(xz) / max_points)))
    xz = np.vstack([xz[::stride], xz[-1:]]) if (len(xz) - 1) % stride else xz[::stride]
    keep = np.concatenate([[True], np.linalg.norm(np.diff(xz, axis=0), axis=1) > 1e-6])
    xz = xz[keep]
    if len(xz) == 1:  # a still point: a square mark
        xz = xz + np.array([[-0.5 * width_m, 0.0], [0.5 * width_m, 0.0]])
    tangent = np.gradient(xz, axis=0)
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-12)
    normal = np.column_stack([-tangent[:, 1], tangent[:, 0]])
    sides = [xz - 0.5 * width_m * normal, xz + 0.5 * width_m * normal]
    ribbon = np.stack(sides, axis=1).reshape(-1, 2)  # alternating sides along the path
    vertices = np.vstack([ribbon[:, 0], np.full(len(ribbon), y_m), ribbon[:, 1]])
    return vertices, _strip_faces(len(xz))


def _strip_faces(n: int) -> np.ndarray:
    """Faces of a triangle strip over vertex pairs (2i, 2i + 1), i = 0..n-1."""
    i = 2 * np.arange(n - 1)
    return np.hstack([np.vstack([i, i + 1, i + 2]), np.vstack([i + 1, i + 3, i + 2])]).astype(
        np.int32)


def ground_meshes(x_m: np.ndarray, z_m: np.ndarray, y_range_m: tuple[float, float] = GROUND_Y_RANGE_M,
                  depth_m: float = GROUND_DEPTH_M) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The ground with the profile z(x) across y_range_m: its top "surface" and its "section",
    the vertical face at y_range_m[0] from the profile down to depth_m below its lowest point.
    Values are (vertices 3 x 2N, faces) of `_strip_faces`."""
    x, z = np.asarray(x_m, dtype=float), np.asarray(z_m, dtype=float)
    y_front, y_back = y_range_m
    bottom = np.full_like(z, np.min(z) - depth_m)

    def strip(first: np.ndarray, second: np.ndarray) -> np.ndarray:
        return np.stack([first, second], axis=2).reshape(3, -1)

    surface = strip(np.vstack([x, np.full_like(x, y_front), z]),
                    np.vstack([x, np.full_like(x, y_back), z]))
    section = strip(np.vstack([x, np.full_like(x, y_front), z]),
                    np.vstack([x, np.full_like(x, y_front), bottom]))
    faces = _strip_faces(len(x))
    return {"surface": (surface, faces), "section": (section, faces)}


def draw_ground(meshcat: Meshcat, x_m: np.ndarray, z_m: np.ndarray) -> str:
    """Draws the ground with the profile z(x) (`ground_meshes`) in place of Meshcat's grid.
    Returns its Meshcat path."""
    path = f"{ANNOTATIONS}/ground"
    for part, rgba in (("surface", GROUND_SURFACE_RGBA), ("section", GROUND_SECTION_RGBA)):
        vertices, faces = ground_meshes(x_m, z_m)[part]
        meshcat.SetTriangleMesh(f"{path}/{part}", np.asfortranarray(vertices),
                                np.asfortranarray(faces), rgba)
    meshcat.SetProperty("/Grid", "visible", False)
    return path


def draw_path(meshcat: Meshcat, name: str, xz_points: np.ndarray, rgba: Rgba, y_m: float,
              width_m: float) -> str:
    """Draws a world-frame path (N x 2 rows of [x, z]) as a strip (`ribbon_mesh`). Returns its
    Meshcat path."""
    vertices, faces = ribbon_mesh(xz_points, y_m, width_m)
    path = f"{ANNOTATIONS}/{name}"
    meshcat.SetTriangleMesh(path, np.asfortranarray(vertices), np.asfortranarray(faces), rgba)
    return path


def prepare_scene(meshcat: Meshcat, scenario: Scenario) -> None:
    """Before a run: the original ground over the travel and the camera on the machine's side."""
    x_range = travel_x_range(scenario)
    light_from_the_camera(meshcat)
    x = np.linspace(*x_range, int(round((x_range[1] - x_range[0]) / PROFILE_STEP_M)) + 1)
    draw_ground(meshcat, x, original_ground_m(scenario, x))
    look_from_the_side(meshcat, x_range)


def draw_run(meshcat: Meshcat, result: SimulationResult) -> list[str]:
    """After a run: the ground as cut (`ground_profile.ground_as_cut`), the blade edge's world
    path (red), its desired elevation at the same world x (green,
    SimulationResult.desired_elevation_m) and, if the body moved, the body origin's path: the
    ground under the tracks (blue). Returns their Meshcat paths."""
    logs = result.logs
    paths = [draw_ground(meshcat, *ground_as_cut(result, travel_x_range(result.scenario)))]
    edge = logs["edge_position"]
    paths.append(draw_path(meshcat, "blade_edge_path", edge, EDGE_PATH_RGBA, EDGE_PATH_Y_M,
                           EDGE_PATH_WIDTH_M))
    desired = np.column_stack([edge[:, 0], result.desired_elevation_m])
    paths.append(draw_path(meshcat, "desired_edge_path", desired, DESIRED_PATH_RGBA,
                           DESIRED_PATH_Y_M, DESIRED_PATH_WIDTH_M))
    body_xz = logs["body_pose"][:, :2]
    if np.ptp(body_xz, axis=0).max() > 1e-6:
        paths.append(draw_path(meshcat, "body_origin_path", body_xz, BODY_PATH_RGBA,
                               BODY_PATH_Y_M, BODY_PATH_WIDTH_M))
    return paths


SEEK_SCRIPT = """<script>
  // dozer_drake: meshcat.html#t=SECONDS opens the recording paused at that time.
  (function () {
    const match = /[#&]t=([0-9.]+)/.exec(window.location.hash);
    if (!match) return;
    const time = parseFloat(match[1]);
    const timer = setInterval(function () {
      if (viewer.animator.actions.length === 0) return;  // the recording is not loaded yet
      clearInterval(timer);
      viewer.animator.pause();
      viewer.animator.seek(time);
    }, 20);
  })();
</script>
"""
"""Appended to Meshcat's static HTML: Meshcat's viewer plays the recording once on load and
then shows its start again; a URL fragment t=SECONDS shows one moment instead."""


def save_recording_html(meshcat: Meshcat, path: str | Path) -> Path:
    """Writes Meshcat's current scene and recorded animation as one self-contained HTML file
    that plays offline; PATH#t=SECONDS opens it paused at that time (`SEEK_SCRIPT`)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    html = meshcat.StaticHtml()
    body_end = html.rindex("</body>")
    path.write_text(html[:body_end] + SEEK_SCRIPT + html[body_end:], encoding="utf-8")
    return path


LOGGER_CLASS = "VectorLogSink"


def graphviz_source(diagram: Diagram, max_depth: int = 1, loggers: bool = False) -> str:
    """The diagram's Graphviz source (`GetGraphvizString`); without loggers, the VectorLogSink
    nodes (one per logged signal, see build.diagram.logged_outputs) and the edges into them are left
    out, which halves the picture and leaves every system that computes something."""
    source = diagram.GetGraphvizString(max_depth=max_depth)
    if loggers:
        return source
    kept, block, dropped = [], [], set()
    for line in source.splitlines(keepends=True):
        if block or re.match(r"s\d+ \[", line):
            block.append(line)
            if line.rstrip() == ">];":  # the end of a node's HTML label
                if f"<B>{LOGGER_CLASS}</B>" in "".join(block):
                    dropped.add(block[0].split(" ", 1)[0])
                else:
                    kept += block
                block = []
            continue
        kept.append(line)
    edge = re.compile(r"\S+ -> (s\d+):")
    return "".join(line for line in kept
                   if not ((match := edge.match(line)) and match.group(1) in dropped))


def render_diagram(diagram: Diagram, out_dir: str | Path, max_depths: tuple[int, ...] = (1, 2),
                   loggers: bool = False) -> list[Path]:
    """Writes the diagram's Graphviz rendering (`graphviz_source`, with or without the loggers)
    as diagram.svg and diagram.png (max_depth = max_depths[0]) and diagram_depth<N>.svg/png for
    each further depth that shows more (a diagram without nested diagrams looks the same at
    every depth >= 1). Needs Graphviz's `dot` on PATH and pydot; raises RuntimeError saying
    what to install otherwise."""
    if shutil.which("dot") is None:
        raise RuntimeError("Graphviz's `dot` is not on PATH: install Graphviz (Debian/Ubuntu: "
                           "apt-get install graphviz) to render diagrams")
    try:
        import pydot
    except ImportError as error:
        raise RuntimeError("pydot is not installed: pip install pydot (or the package's "
                           "[render] extra)") from error
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written, rendered = [], set()
    for i, depth in enumerate(max_depths):
        dot_source = graphviz_source(diagram, depth, loggers)
        if dot_source in rendered:
            continue
        rendered.add(dot_source)
        (graph,) = pydot.graph_from_dot_data(dot_source)
        stem = "diagram" if i == 0 else f"diagram_depth{depth}"
        for suffix, write in ((".svg", graph.write_svg), (".png", graph.write_png)):
            target = out / f"{stem}{suffix}"
            write(str(target))
            written.append(target)
    return written
