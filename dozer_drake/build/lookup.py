"""`find_system`: a system of a nested diagram by its path ("machine/hydraulics")."""

from __future__ import annotations

from pydrake.systems.framework import Diagram, System


def find_system(diagram: Diagram, path: str) -> System:
    """The system at `path` in `diagram`: the names of nested subsystems joined by "/", e.g.
    "machine/hydraulics", "controller/nmpc" or a root logger "log_edge_position".

    Raises LookupError naming the path, the diagram where the lookup stopped and the names of
    its subsystems (or, past a leaf system, that it has none)."""
    system, walked = diagram, []
    for name in path.split("/"):
        where = repr("/".join(walked)) if walked else f"the diagram {diagram.get_name()!r}"
        if not isinstance(system, Diagram):
            raise LookupError(f"find_system: no system {path!r}: {where} is a "
                              f"{type(system).__name__}, not a diagram, so it has no "
                              f"subsystem {name!r}")
        if not system.HasSubsystemNamed(name):
            children = ", ".join(sorted(s.get_name() for s in system.GetSystems()))
            raise LookupError(f"find_system: no system {path!r}: {where} has no subsystem "
                              f"{name!r}; its subsystems: {children}")
        system = system.GetSubsystemByName(name)
        walked.append(name)
    return system
