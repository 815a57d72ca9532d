"""
The robot's own parameters, from its recordings.

* :mod:`.base`: the base parameters, numerically, for any serial robot.
* :mod:`.friction`: viscous, Coulomb and offset friction per joint.
* :mod:`.excitation`: the periodic trajectories that excite the base parameters.
"""
