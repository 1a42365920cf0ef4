"""The operator's browser panel (viser): 3D view of the robot with its VTR overlays, live plots, tuning,
drag handles and the e-stop. `service.py` is the Zenoh shell; the other modules never import zenoh."""
