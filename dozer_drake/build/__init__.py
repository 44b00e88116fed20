"""Building the diagram from a scenario: the physics its fields imply (`scenario_physics`), the
machine (`machine`) and the controller (`controller`) as two subdiagrams with a port boundary,
the factory that wires them (`diagram`) and `find_system` by path (`lookup`). Above the data
modules, model/ and systems/; below the simulation and the commands."""
