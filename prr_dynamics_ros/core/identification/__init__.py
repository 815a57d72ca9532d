"""
The robot's own parameters, from its recordings.

* :mod:`.base`: the base parameters, numerically, for any serial robot.
* :mod:`.friction`: viscous, Coulomb and offset friction per joint.
* :mod:`.excitation`: the periodic trajectories that excite the base parameters.
* :mod:`.payload`: the mass, centre of mass and inertia of a payload on the tip link.
* :mod:`.windows`: the window-averaged equations (the inertia term as B̄·Δq̇, no q̈).
"""
