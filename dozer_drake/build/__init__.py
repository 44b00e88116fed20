"""What the diagram is built from: the physics a scenario's fields imply (`scenario_physics`).
Above the data modules and model/, below the diagram factory and the commands."""
