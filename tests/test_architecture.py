"""The package's import graph, read from the source with `ast` (nothing is imported for it): no
import cycles, data modules that import no system and nothing of model/, control/, systems/ or
build/, a model that imports no control, system, analysis, factory, simulation or command, and
the commands (apps/) on top: imported by no module outside them, and the only ones that read a
command line.
Then the cut a deployment makes: the machine's and the controller's factories build nothing of
each other, and each half builds and simulates alone with its inputs fixed.

Every import counts: at module level and inside functions, absolute or relative, `import a.b`
and `from a import b` (b a module or a name in a). Imports under `if TYPE_CHECKING:` do not:
they never run, they name types for annotations.
"""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest

PACKAGE = "dozer_drake"
ROOT = Path(__file__).resolve().parents[1] / PACKAGE

EXPECTED_IMPORT_CYCLES: list[set[str]] = []
"""Import cycles known to be resolved elsewhere, each as the set of modules in it: remove an
entry once its cycle is gone (the test fails on a listed cycle that no longer exists)."""

DATA_MODULES = ["dozer_drake.units", "dozer_drake.errors", "dozer_drake.parameters",
                "dozer_drake.nmpc_settings", "dozer_drake.scenario", "dozer_drake.study",
                "dozer_drake.overrides", "dozer_drake.reference"]
"""Modules of plain data, which import (transitively) no module that defines a LeafSystem,
and nothing of the layers above them (DATA_MAY_NOT_IMPORT). Record modules under control/ (a
file name containing "record") are added to them for the LeafSystem check."""

DATA_MAY_NOT_IMPORT = ("dozer_drake.model", "dozer_drake.control", "dozer_drake.systems",
                       "dozer_drake.build")
"""Packages (with everything in them) that no data module imports, transitively: the data
layer knows no model function (the parameters <-> physics cycle of < 0.2), no solver and no
system."""

COMMANDS = "dozer_drake.apps"
"""The commands' package (the console command, the benchmarks, the sweep's and compare's
command lines): on top of everything, imported by nothing outside it."""

MODEL_MAY_NOT_IMPORT = ("dozer_drake.control", "dozer_drake.systems", "dozer_drake.build",
                        "dozer_drake.loading", "dozer_drake.analysis",
                        "dozer_drake.simulation", "dozer_drake.study_runner", COMMANDS)
"""Modules (and packages, with everything in them) that no model/ module imports."""

DRAKE_LEAF_SYSTEMS = {"LeafSystem", "VectorSystem"}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _parse_package() -> dict[str, tuple[ast.Module, bool]]:
    """Module name -> (its syntax tree, whether it is a package's __init__)."""
    return {_module_name(path): (ast.parse(path.read_text(), str(path)), path.stem == "__init__")
            for path in sorted(ROOT.rglob("*.py"))}


MODULES = _parse_package()


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _imports(tree: ast.AST):
    """Every Import and ImportFrom node, skipping `if TYPE_CHECKING:` bodies."""
    for node in ast.iter_child_nodes(tree):
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            for child in node.orelse:
                yield from _imports_in(child)
            continue
        yield from _imports_in(node)


def _imports_in(node: ast.AST):
    if isinstance(node, (ast.Import, ast.ImportFrom)):
        yield node
    else:
        yield from _imports(node)


def _owning_module(name: str) -> str | None:
    """The longest package module that `name` (a dotted name) lies in."""
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def _with_parents(module: str) -> list[str]:
    """A module and the packages above it (importing it runs their __init__ first)."""
    parts = module.split(".")
    return [".".join(parts[:i]) for i in range(1, len(parts) + 1)
            if ".".join(parts[:i]) in MODULES]


def _base_of_relative(module: str, level: int, is_package: bool) -> str:
    parts = module.split(".")
    if not is_package:
        parts = parts[:-1]
    return ".".join(parts[:len(parts) - (level - 1)])


def _resolved_imports(module: str) -> list[tuple[str, str, str]]:
    """(imported module, local name, name in that module or "" for the module itself) for each
    package-internal import of `module`."""
    tree, is_package = MODULES[module]
    found = []
    for node in _imports(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                target = _owning_module(alias.name)
                if target is not None:
                    local = alias.asname or alias.name.split(".")[0]
                    found.append((target, local, ""))
            continue
        base = node.module or ""
        if node.level:
            prefix = _base_of_relative(module, node.level, is_package)
            base = f"{prefix}.{base}" if base else prefix
        for alias in node.names:
            local = alias.asname or alias.name
            if f"{base}.{alias.name}" in MODULES:
                found.append((f"{base}.{alias.name}", local, ""))
            elif (target := _owning_module(base)) is not None:
                found.append((target, local, alias.name))
    return found


def import_graph() -> dict[str, set[str]]:
    """Module -> the package modules it imports (the packages they lie in included)."""
    graph = {}
    for module in MODULES:
        targets = set()
        for target, _, _ in _resolved_imports(module):
            targets.update(_with_parents(target))
        targets.discard(module)
        graph[module] = targets
    return graph


def leaf_system_modules() -> set[str]:
    """Modules that define a class deriving from LeafSystem, directly or through package
    classes (followed across modules through their imports)."""
    systems: set[tuple[str, str]] = set()
    classes = {(module, node.name): node for module, (tree, _) in MODULES.items()
               for node in ast.walk(tree) if isinstance(node, ast.ClassDef)}
    imported = {module: {local: (target, name) for target, local, name
                         in _resolved_imports(module)} for module in MODULES}

    def base_key(module: str, base: ast.expr) -> tuple[str, str] | None:
        if isinstance(base, ast.Name):
            if (module, base.id) in classes:
                return module, base.id
            source = imported[module].get(base.id)
            return source if source and source[1] else None
        if isinstance(base, ast.Attribute) and isinstance(base.value, ast.Name):
            source = imported[module].get(base.value.id)
            if source and not source[1]:
                return source[0], base.attr
        return None

    def drake_leaf(base: ast.expr) -> bool:
        name = base.id if isinstance(base, ast.Name) else getattr(base, "attr", None)
        return name in DRAKE_LEAF_SYSTEMS

    changed = True
    while changed:
        changed = False
        for (module, name), node in classes.items():
            if (module, name) in systems:
                continue
            if any(drake_leaf(b) or base_key(module, b) in systems for b in node.bases):
                systems.add((module, name))
                changed = True
    return {module for module, _ in systems}


def _reachable(graph: dict[str, set[str]], start: str) -> dict[str, str | None]:
    """Every module `start` imports transitively -> the module it was reached from."""
    parent: dict[str, str | None] = {start: None}
    stack = [start]
    while stack:
        module = stack.pop()
        for target in sorted(graph[module]):
            if target not in parent:
                parent[target] = module
                stack.append(target)
    return parent


def _path(parent: dict[str, str | None], end: str) -> str:
    chain = [end]
    while parent[chain[-1]] is not None:
        chain.append(parent[chain[-1]])
    return " -> ".join(reversed(chain))


def strongly_connected_components(graph: dict[str, set[str]]) -> list[set[str]]:
    """Tarjan's algorithm: the components of more than one module (the import cycles)."""
    index, low, on_stack, stack, components = {}, {}, set(), [], []

    def visit(module: str) -> None:
        index[module] = low[module] = len(index)
        stack.append(module)
        on_stack.add(module)
        for target in sorted(graph[module]):
            if target not in index:
                visit(target)
                low[module] = min(low[module], low[target])
            elif target in on_stack:
                low[module] = min(low[module], index[target])
        if low[module] == index[module]:
            component = set()
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.add(member)
                if member == module:
                    break
            if len(component) > 1:
                components.append(component)

    for module in sorted(graph):
        if module not in index:
            visit(module)
    return components


def _cycle_in(graph: dict[str, set[str]], component: set[str]) -> str:
    """One cycle through the component's first module, as "a -> b -> a"."""
    start = min(component)
    sub = {m: graph[m] & component for m in component}
    parent = _reachable(sub, start)
    back = next(m for m in sorted(component) if start in sub[m] and m in parent)
    return _path(parent, back) + f" -> {start}"


GRAPH = import_graph()


def test_the_graph_sees_the_package():
    """The parser finds the modules and the imports it must (a guard against a parser that
    finds nothing and so passes everything)."""
    assert {"dozer_drake.build.diagram", "dozer_drake.scenario", "dozer_drake.systems.plant",
            "dozer_drake.model.physics"} <= set(MODULES)
    assert "dozer_drake.systems.plant" in GRAPH["dozer_drake.build.machine"]
    assert "dozer_drake.model.physics" in GRAPH["dozer_drake.systems.hydraulics"]
    # A function-level import (the bench's statistics import the simulation inside run_once).
    assert "dozer_drake.simulation" in GRAPH["dozer_drake.apps.bench.statistics"]
    # Subclasses found through a package class (EdgeForceToGeneralized derives from
    # _PlantStateUser).
    systems = leaf_system_modules()
    assert {"dozer_drake.systems.plant", "dozer_drake.systems.valve",
            "dozer_drake.systems.terrain"} <= systems
    assert not systems & {"dozer_drake.scenario", "dozer_drake.model.physics"}


def test_parser_resolves_relative_and_module_imports():
    module = "dozer_drake.systems.probe"
    tree = ast.parse("from . import valve\nfrom ..model import physics\n"
                     "from .plant import BladeEdgeSensor\nimport dozer_drake.reference as r\n"
                     "def f():\n    from dozer_drake import units\n"
                     "from typing import TYPE_CHECKING\n"
                     "if TYPE_CHECKING:\n    from dozer_drake import diagram\n")
    MODULES[module] = (tree, False)
    try:
        found = {(target, name) for target, _, name in _resolved_imports(module)}
    finally:
        del MODULES[module]
    assert found == {("dozer_drake.systems.valve", ""), ("dozer_drake.model.physics", ""),
                     ("dozer_drake.systems.plant", "BladeEdgeSensor"),
                     ("dozer_drake.reference", ""), ("dozer_drake.units", "")}


def test_no_import_cycles():
    components = strongly_connected_components(GRAPH)
    unexpected = [c for c in components if c not in EXPECTED_IMPORT_CYCLES]
    assert not unexpected, "import cycles:\n" + "\n".join(_cycle_in(GRAPH, c)
                                                           for c in unexpected)
    gone = [c for c in EXPECTED_IMPORT_CYCLES if c not in components]
    assert not gone, f"no longer cycles, remove them from EXPECTED_IMPORT_CYCLES: {gone}"


def _data_modules() -> list[str]:
    records = [m for m in MODULES
               if m.startswith("dozer_drake.control.") and "record" in m.rpartition(".")[2]]
    return DATA_MODULES + records


@pytest.mark.parametrize("module", _data_modules())
def test_data_modules_import_no_system(module):
    assert module in MODULES
    systems = leaf_system_modules()
    parent = _reachable(GRAPH, module)
    reached = sorted(set(parent) & systems)
    assert not reached, "imports a module that defines a LeafSystem:\n" + "\n".join(
        _path(parent, m) for m in reached)


def _forbidden(module: str, packages) -> list[str]:
    """The chains by which `module` imports (transitively) a module of `packages`."""
    parent = _reachable(GRAPH, module)
    return [_path(parent, m) for m in sorted(parent)
            if any(m == f or m.startswith(f + ".") for f in packages)]


@pytest.mark.parametrize("module", DATA_MODULES)
def test_data_modules_import_no_model_control_system_or_build(module):
    assert module in MODULES
    forbidden = _forbidden(module, DATA_MAY_NOT_IMPORT)
    assert not forbidden, "\n".join(forbidden)


def test_the_layer_checks_see_the_imports_they_forbid():
    """Guards against checks that pass by seeing nothing: the layers above import what the
    data layer may not (scenario_physics imports model/, loading imports build/ and control/),
    and a data module with such an import would be caught."""
    assert _forbidden("dozer_drake.build.scenario_physics", ("dozer_drake.model",))
    assert _forbidden("dozer_drake.loading", ("dozer_drake.build", "dozer_drake.control"))
    module = "dozer_drake.scenario"
    saved = GRAPH[module]
    GRAPH[module] = saved | {"dozer_drake.model.physics"}
    try:
        assert _forbidden(module, DATA_MAY_NOT_IMPORT) == [
            "dozer_drake.scenario -> dozer_drake.model.physics"]
    finally:
        GRAPH[module] = saved


@pytest.mark.parametrize("module", sorted(m for m in MODULES
                                          if m.startswith("dozer_drake.model.")))
def test_model_imports_no_control_system_analysis_factory_or_command(module):
    forbidden = _forbidden(module, MODEL_MAY_NOT_IMPORT)
    assert not forbidden, "\n".join(forbidden)


def _in(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


def _commands_imported_from_outside(graph: dict[str, set[str]]) -> list[str]:
    """'importer -> command module' for each import of apps/ by a module outside it."""
    return [f"{module} -> {target}" for module, targets in sorted(graph.items())
            if not _in(module, COMMANDS) for target in sorted(targets) if _in(target, COMMANDS)]


def test_the_commands_are_on_top_imported_by_nothing_else():
    """Nothing below the commands imports them (their package is the top layer: a library
    function that needs a command's code is a library function in the wrong place)."""
    assert not _commands_imported_from_outside(GRAPH)
    # Seen: the console command imports the other commands, and an import from below is caught.
    assert {f"{COMMANDS}.sweep", f"{COMMANDS}.compare", f"{COMMANDS}.sweep_bench",
            f"{COMMANDS}.bench.main"} <= GRAPH[f"{COMMANDS}.cli"]
    graph = dict(GRAPH, **{"dozer_drake.study_runner": GRAPH["dozer_drake.study_runner"]
                           | {f"{COMMANDS}.sweep"}})
    assert _commands_imported_from_outside(graph) == [
        f"dozer_drake.study_runner -> {COMMANDS}.sweep"]


def _reads_a_command_line(module: str) -> bool:
    tree, _ = MODULES[module]
    return any(isinstance(node, (ast.Import, ast.ImportFrom))
               and any(alias.name == "argparse" for alias in node.names)
               or (isinstance(node, ast.ImportFrom) and node.module == "argparse")
               for node in ast.walk(tree))


def test_every_folder_of_modules_is_a_package():
    """setuptools' find_packages (pyproject.toml) installs only folders with an __init__.py:
    a folder of modules without one works from the source tree and is missing once
    installed."""
    folders = {path.parent for path in ROOT.rglob("*.py")}
    assert ROOT / "apps" / "bench" in folders
    assert [f for f in sorted(folders) if not (f / "__init__.py").is_file()] == []


def test_only_the_commands_read_a_command_line():
    """Every module that parses arguments (imports argparse) lies in apps/: the commands' old
    modules (dozer_drake.cli, bench, sweep, sweep_bench, compare) are gone, not shims."""
    readers = sorted(m for m in MODULES if _reads_a_command_line(m))
    assert readers and all(_in(m, COMMANDS) for m in readers), readers
    gone = {"dozer_drake.cli", "dozer_drake.bench", "dozer_drake.sweep",
            "dozer_drake.sweep_bench", "dozer_drake.compare"}
    assert not gone & set(MODULES)


# --- The cut between the machine and the controller ----------------------------------------

MACHINE_FACTORY, CONTROLLER_FACTORY = "dozer_drake.build.machine", "dozer_drake.build.controller"
MACHINE_ONLY = (MACHINE_FACTORY, "dozer_drake.systems.plant", "dozer_drake.systems.hydraulics",
                "dozer_drake.systems.soil", "dozer_drake.systems.body_motion")
"""Modules of the machine's systems, which the controller's factory does not import."""
CONTROLLER_ONLY = (CONTROLLER_FACTORY, "dozer_drake.control", "dozer_drake.systems.nmpc",
                   "dozer_drake.systems.previewer", "dozer_drake.systems.delay_compensator",
                   "dozer_drake.systems.load_observer", "dozer_drake.systems.measurement_filter",
                   "dozer_drake.systems.test_law")
"""Modules of the controller's systems, which the machine's factory does not import."""


def _imported_directly(module: str, packages) -> list[str]:
    return sorted(m for m in GRAPH[module]
                  if any(m == p or m.startswith(p + ".") for p in packages))


def test_the_machine_and_the_controller_factories_build_nothing_of_each_other():
    """What the controller knows of the machine comes through its ports or its own model
    (`build.controller` builds its spool predictor from systems.valve, as the machine builds
    its valve); direct imports, since systems.terrain holds a system of each half."""
    assert not _imported_directly(MACHINE_FACTORY, CONTROLLER_ONLY)
    assert not _imported_directly(CONTROLLER_FACTORY, MACHINE_ONLY)
    # The lists are seen: each factory imports modules of its own list.
    assert _imported_directly(MACHINE_FACTORY, MACHINE_ONLY[1:])
    assert _imported_directly(CONTROLLER_FACTORY, CONTROLLER_ONLY[1:])


SENSED = {"sensors.enabled": True, "delays.measurement_s": 0.01,
          "delays.valve_dead_time_s": 0.02}
MACHINE_CASES = {"nmpc": ("stationary", {}), "nmpc_sensed": ("stationary", SENSED),
                 "terrain": ("trench_terrain", {}), "test_law": ("plant_stationary", {})}
"""Scenarios whose body stands (or drives at constant speed on level ground: the terrain's),
so that nothing loads the held blade but gravity (trench's knot spline accelerates the body
slightly from the start)."""
HOLD_S = 1.0
EDGE_LEVER_M = 3.41
"""Distance of the blade edge from joint 1 (3.35 m along the arm, 0.62 m below it)."""


def _machine_alone(scenario, command: float):
    from pydrake.systems.analysis import ApplySimulatorConfig, Simulator

    from dozer_drake.systems.command_stamp import command_message

    from dozer_drake.build.machine import build_machine, set_machine_initial_state

    machine = build_machine(scenario)
    simulator = Simulator(machine)
    ApplySimulatorConfig(scenario.simulator, simulator)
    context = simulator.get_mutable_context()
    # Message 1, sent at t = 0, the command throughout its plan, with no reference (the valve
    # driver's band off): the driver passes it until its watchdog time.
    size = machine.GetInputPort("command_plan").size()
    for name, value in command_message([command] * size, 1, 0.0).items():
        machine.GetInputPort(name).FixValue(context, value)
    set_machine_initial_state(machine, context, scenario)
    simulator.Initialize()

    def output(name):
        return machine.GetOutputPort(name).Eval(context).copy()

    return machine, simulator, output


@pytest.mark.parametrize("case", MACHINE_CASES)
def test_the_machine_alone_holds_the_blade_with_the_valve_centred(case):
    """A centred valve closes every path (the deadband; the model has no leakage), so the
    chambers are sealed and the blade held while the body stands or drives at constant speed
    on level ground: nothing moves but by the integrator's error."""
    from dozer_drake.build.machine import COMMAND_INPUTS
    from dozer_drake.build.scenario_physics import initial_conditions
    from dozer_drake.loading import load_scenario
    from dozer_drake.model.physics import holding_pressures

    name, overrides = MACHINE_CASES[case]
    scenario = load_scenario(name, overrides=dict(overrides, duration_s=HOLD_S))
    machine, simulator, output = _machine_alone(scenario, 0.0)
    assert [machine.get_input_port(i).get_name()
            for i in range(machine.num_input_ports())] == list(COMMAND_INPUTS)
    initial = initial_conditions(scenario)
    theta0 = initial.theta1_rad
    pressures0, edge0 = output("true_pressures"), output("true_edge_position")
    # Started where the blade is held (no edge load in these scenarios).
    np.testing.assert_allclose(pressures0, holding_pressures(
        scenario.plant.arm, scenario.plant.cylinder, theta0, scenario.initial_pressure_a_pa,
        body_pitch=initial.body_pose[2]), rtol=1e-12)
    simulator.AdvanceTo(HOLD_S)
    theta, theta_dot = output("true_joint_state")
    # The static-equilibrium bounds of test_diagram.test_static_equilibrium_holds: 1e-6 rad,
    # 1 kPa; the edge moves with the body (speed_m_s along x) and by the joint's drift times
    # its lever.
    assert abs(theta - theta0) < 1e-6 and abs(theta_dot) < 1e-6
    np.testing.assert_allclose(output("true_pressures"), pressures0, rtol=0, atol=1e3)
    np.testing.assert_allclose(output("true_edge_position"),
                               edge0 + [scenario.body_motion.speed_m_s * HOLD_S, 0.0],
                               rtol=0, atol=EDGE_LEVER_M * 1e-6)
    sensed, true = output("joint"), output("true_joint_state")
    if not scenario.sensors.enabled:
        assert np.array_equal(sensed, true)  # the exact signals
        return
    # Through the joint sensor: its noise, bias and quantisation, not the exact angle.
    joint = scenario.sensors.joint
    bound = (abs(joint.angle_bias_rad) + 6 * joint.angle_noise_rad  # 6 sigma: 1e-9 to fail
             + joint.angle_resolution_rad / 2 + 1e-6)
    assert sensed[0] != true[0] and abs(sensed[0] - true[0]) < bound


def test_the_machine_alone_opens_its_valve_the_dead_time_after_a_command():
    """The pilot stage is the machine's: a command fixed at its input reaches the spool
    delays.valve_dead_time_s later, and then lowers the blade (a positive command extends the
    cylinders) far beyond the centred valve's drift of 1e-6 rad."""
    from dozer_drake.loading import load_scenario

    scenario = load_scenario("trench", overrides={"delays.valve_dead_time_s": 0.025,
                                                  "duration_s": 0.5,
                                                  # a watchdog beyond the test's 0.5 s
                                                  "valve_driver.watchdog_periods": 100})
    dead_time = scenario.delays.valve_dead_time_s
    _, simulator, output = _machine_alone(scenario, 0.5)
    theta0 = output("true_joint_state")[0]
    simulator.AdvanceTo(dead_time - 1e-4)
    assert np.array_equal(output("true_spool"), [0.0, 0.0])
    simulator.AdvanceTo(dead_time + 0.02)
    assert output("true_spool")[0] > 0.0
    simulator.AdvanceTo(0.5)
    assert output("true_joint_state")[0] < theta0 - 1e-3


CONTROLLER_CASES = {
    "nmpc": ("trench", {}, {"joint", "pressures", "body_pose", "body_velocity", "spool"}),
    # The spool predicted (no spool input), the load observer's body acceleration.
    "nmpc_sensed": ("trench", dict(SENSED, **{"delays.compensate": True,
                                              "estimator.enabled": True}),
                    {"joint", "pressures", "body_pose", "body_velocity", "body_acceleration"}),
    "nmpc_terrain": ("trench_terrain", {"nmpc.previewer.kind": "terrain"},
                     {"joint", "pressures", "body_pose", "body_velocity", "spool", "ground"}),
    "test_law": ("plant_stationary", {}, {"joint"}),
    # A joint held fixed under sensors is a frozen sensor after fault_handling.freeze_s: longer
    # than the test runs.
    "test_law_sensed": ("plant_stationary", {"sensors.enabled": True,
                                             "fault_handling.freeze_s": 5.0}, {"joint"}),
}


def _controller_alone(scenario, inputs: dict):
    from pydrake.systems.analysis import Simulator

    from dozer_drake.build.controller import build_controller, set_controller_initial_state

    from pydrake.systems.framework import DiagramBuilder

    from dozer_drake.systems.fault_injection import SampleStamp

    builder = DiagramBuilder()
    controller = builder.AddSystem(build_controller(scenario))
    # Each checked input comes with its sample's stamp (`build.diagram`), fresh at any time.
    assert {controller.get_input_port(i).get_name()
            for i in range(controller.num_input_ports())} == set(inputs) | {
                f"{name}_stamp" for name in inputs}
    stamp = builder.AddSystem(SampleStamp(scenario.sensors.sample_period_s))
    for name in inputs:
        builder.Connect(stamp.get_output_port(), controller.GetInputPort(f"{name}_stamp"))
    simulator = Simulator(builder.Build())
    context = controller.GetMyMutableContextFromRoot(simulator.get_mutable_context())
    for name, value in inputs.items():
        controller.GetInputPort(name).FixValue(context, value)
    set_controller_initial_state(controller, context)
    simulator.Initialize()
    return simulator, lambda name: controller.GetOutputPort(name).Eval(context).copy()


def _machine_reading(scenario, names) -> dict:
    """What the machine's outputs of these names read at the scenario's initial state."""
    _, _, output = _machine_alone(scenario, 0.0)
    return {name: output(name) for name in names}


@pytest.mark.parametrize("case", [c for c in CONTROLLER_CASES if c.startswith("nmpc")])
def test_the_nmpc_controller_alone_commands_at_each_sample_with_its_solve_record(case):
    from dozer_drake.control.records import SolveRecord
    from dozer_drake.loading import load_scenario

    name, overrides, input_names = CONTROLLER_CASES[case]
    scenario = load_scenario(name, overrides=overrides)
    inputs = _machine_reading(scenario, input_names)
    simulator, output = _controller_alone(scenario, inputs)
    ts, eps = scenario.nmpc.timing.sample_time_s, 1e-4  # eps: inside a sample, past rounding
    for k in range(3):
        simulator.AdvanceTo(k * ts + eps)
        record, command = SolveRecord.from_vector(output("solve_record")), output(
            "valve_command")[0]
        assert record.time_s == pytest.approx(k * ts, abs=1e-12)  # the solve of t_k
        assert record.command == command and -1.0 <= command <= 1.0
        simulator.AdvanceTo((k + 1) * ts - eps)
        assert output("valve_command")[0] == command  # held until the next sample
    if not scenario.sensors.enabled:  # eq. 14's state, as the inputs hold it
        np.testing.assert_array_equal(output("measured_state"), np.concatenate(
            [inputs["joint"], inputs["pressures"], inputs["spool"]]))


@pytest.mark.parametrize("case", [c for c in CONTROLLER_CASES if c.startswith("test_law")])
def test_the_test_law_controller_alone_commands_its_pd_law(case):
    """u = -clip(kp (theta_ref - theta)) for a joint held at 0.02 rad at rest, at the knots of
    the joint reference (plant_stationary: kd = 0): 0 rad at t = 0, 0.06 rad at 1.5 s."""
    from dozer_drake.loading import load_scenario

    name, overrides, input_names = CONTROLLER_CASES[case]
    scenario = load_scenario(name, overrides=overrides)
    law, theta = scenario.test_law, 0.02
    assert law.kd_s_per_rad == 0.0 and law.times_s[:2] == [0.0, 1.5]
    simulator, output = _controller_alone(scenario, {"joint": [theta, 0.0]})
    for t, reference in zip(law.times_s[:2], law.theta1_rad[:2], strict=True):
        simulator.AdvanceTo(t)
        assert output("joint_reference")[0] == pytest.approx(reference, abs=1e-12)
        expected = -np.clip(law.kp_per_rad * (reference - theta), -1.0, 1.0)
        assert output("valve_command")[0] == pytest.approx(expected, abs=1e-9)
