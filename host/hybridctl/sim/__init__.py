"""The simulated world: the table scene and its tags, the renderer and the synthetic camera,
the simulated Panda, the virtual demonstrator, the simulated rig and calibration.

Imported only where a rig is built (the device registry `devices.py`, the demo and the
evaluation): teach, run, perception and transport never import it
(host/tests/test_architecture.py checks this).
"""
