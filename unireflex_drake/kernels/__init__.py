"""Compiled numeric kernels (numba) for the blocks that run at every plant step.

A Python LeafSystem call costs ~10 µs of framework overhead right after a SAP step, and each
numpy or pybind call inside it several more (the step has evicted their code from cache), so
the 1 kHz blocks do their arithmetic here, in one compiled call each, on plain float64 arrays:

- ``rotations``: 6-D rotations, pose errors and slerp (``pose.py``'s functions call these);
- ``serial_chain``: forward kinematics, Jacobian, mass matrix, gravity and Coriolis terms of a
  serial arm, read once from its ``MultibodyPlant`` (checked against the plant to 1e-9);
- ``impedance_law``: the VIC's law (``VariableImpedanceController``);
- ``supervisor``: the safety limits' checks, the torque rate limiter and the energy tank.

No pydrake or torch inside a compiled function. Compiled code is cached on disk
(``cache=True``), so only the first process on a machine pays the compilation (~20 s).
"""
