"""
The robot's own parameters, from its recordings.

* :mod:`.friction`: viscous, Coulomb and offset friction per joint.
"""
