"""The layout keeps the architecture: the message bridge is a leaf, packages depend one way,
the cores import no ROS, modules stay small, tests import no other test module.

Read from the sources (every ``import`` statement, at module level or inside a function), so a
lazy import cannot hide a dependency.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"
MAX_MODULE_LINES = 600

# Packages from the bottom up: each may import only those before it.
PACKAGE_ORDER = (
    "fjrc_msgs_bridge",
    "fjrc_sim",
    "fjrc_controller.trajectory",
    "fjrc_controller.synthesis",
    "fjrc_controller.control",
    "fjrc_controller.recording",
    "fjrc_controller.visualization",
    "fjrc_controller.experiment",
)
# Modules that are plain Python/numpy (or the compiled kernel): no rclpy, no message types.
ROS_FREE = (
    "fjrc_msgs_bridge.errors",
    "fjrc_msgs_bridge.knots",
    "fjrc_msgs_bridge.limits",
    "fjrc_msgs_bridge.parameters",
    "fjrc_msgs_bridge.plausibility",
    "fjrc_msgs_bridge.runtime.latency",
    "fjrc_msgs_bridge.runtime.scheduling",
    "fjrc_sim.link_frames",
    "fjrc_sim.modes",
    "fjrc_sim.plant",
    "fjrc_sim.robot",
    "fjrc_sim.simulator",
    "fjrc_controller.control.desired_torque",
    "fjrc_controller.control.gains",
    "fjrc_controller.control.laws",
    "fjrc_controller.control.supervisor",
    "fjrc_controller.synthesis.certificate",
    "fjrc_controller.synthesis.check",
    "fjrc_controller.synthesis.cli",
    "fjrc_controller.synthesis.inequalities",
    "fjrc_controller.synthesis.inputs",
    "fjrc_controller.synthesis.l2_gain",
    "fjrc_controller.synthesis.problem",
    "fjrc_controller.synthesis.settings",
    "fjrc_controller.synthesis.solver",
    "fjrc_controller.synthesis.vertices",
    "fjrc_controller.trajectory.ik",
    "fjrc_controller.trajectory.path",
    "fjrc_controller.trajectory.planner",
    "fjrc_controller.trajectory.reference",
    "fjrc_controller.visualization.live_view",
    "fjrc_controller.experiment.closed_loop",
    "fjrc_controller.experiment.ablation",
    "fjrc_controller.experiment.torque_rate",
    "fjrc_controller.experiment.latency_schedule",
    "fjrc_controller.control.margins",
    "fjrc_sim.friction",
    "fjrc_sim.drive",
    "fjrc_sim.sensors",
    "fjrc_controller.experiment.scenario",
    "fjrc_controller.experiment.sweep.engines",
    "fjrc_controller.experiment.sweep.worker",
    "fjrc_controller.experiment.sweep.spec",
    "fjrc_controller.experiment.sweep.sampling",
    "fjrc_controller.experiment.sweep.store",
    "fjrc_controller.experiment.sweep.runner",
    "fjrc_controller.experiment.sweep.metrics",
    "fjrc_controller.experiment.sweep.variables",
    "fjrc_controller.experiment.sweep.dask_engine",
)
ROS_MODULES = ("rclpy", "rosidl", "builtin_interfaces", "rosgraph_msgs")


def module_name(path: Path) -> str:
    parts = list(path.relative_to(SRC).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imports_of(path: Path) -> set[str]:
    """Every module ``path`` imports (``from a.b import c`` gives ``a.b`` and ``a.b.c``)."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module)
            found.update(f"{node.module}.{alias.name}" for alias in node.names)
    return found


MODULES = {module_name(path): path for path in SRC.rglob("*.py")}
GRAPH = {name: {m for m in imports_of(path) if m in MODULES and m != name} for name, path in MODULES.items()}


def package_of(module: str) -> str:
    return max((p for p in PACKAGE_ORDER if module == p or module.startswith(p + ".")), key=len, default="")


def test_every_module_belongs_to_a_package_of_the_layout():
    assert not [m for m in MODULES if m != "fjrc_controller" and not package_of(m)]


def test_the_message_bridge_imports_no_other_fjrc_package():
    outside = {
        name: sorted(m for m in imports_of(path) if m.split(".")[0] in ("fjrc_sim", "fjrc_controller"))
        for name, path in MODULES.items()
        if name.startswith("fjrc_msgs_bridge")
    }
    assert not {name: found for name, found in outside.items() if found}


def test_packages_depend_only_on_those_below_them():
    upward = []
    for name, targets in GRAPH.items():
        here = package_of(name)
        if not here:
            continue
        for target in targets:
            there = package_of(target)
            if there and there != here and PACKAGE_ORDER.index(there) > PACKAGE_ORDER.index(here):
                upward.append(f"{name} -> {target}")
    assert not upward


def test_no_import_cycle_between_modules():
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    cycles = []

    def visit(module: str, path: list[str]) -> None:
        state[module] = 1
        for target in sorted(GRAPH[module]):
            if state.get(target) == 1:
                cycles.append(path[path.index(target) :] + [target])
            elif target not in state:
                visit(target, path + [target])
        state[module] = 2

    for module in sorted(GRAPH):
        if module not in state:
            visit(module, [module])
    assert not cycles


@pytest.mark.parametrize("module", ROS_FREE)
def test_a_core_imports_no_ros_even_indirectly(module):
    assert module in MODULES, f"{module} is listed as a core but does not exist"
    seen, todo, ros = set(), [module], []
    while todo:
        current = todo.pop()
        if current in seen:
            continue
        seen.add(current)
        for imported in imports_of(MODULES[current]):
            top = imported.split(".")[0]
            if top in ROS_MODULES or top.endswith("_msgs"):
                ros.append(f"{current} imports {imported}")
        todo.extend(GRAPH[current])
    assert not ros


def test_no_module_is_over_600_lines():
    files = [*SRC.rglob("*.py"), *(ROOT / "tests").rglob("*.py"), *(ROOT / "scripts").glob("*.py")]
    lines = {str(f.relative_to(ROOT)): len(f.read_text().splitlines()) for f in files}
    long = {name: n for name, n in lines.items() if n > MAX_MODULE_LINES}
    assert not long


def test_no_test_module_imports_another_test_module_or_conftest():
    offending = {}
    for path in (ROOT / "tests").rglob("*.py"):
        tops = {m: m.split(".")[0] for m in imports_of(path)}
        found = sorted(m for m, top in tops.items() if top.startswith("test_") or top == "conftest")
        if found:
            offending[str(path.relative_to(ROOT))] = found
    assert not offending
