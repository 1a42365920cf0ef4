"""sim: CENTAURO emulated in MuJoCo. `core` is the physics without Zenoh; `service` wires it to the graph."""
