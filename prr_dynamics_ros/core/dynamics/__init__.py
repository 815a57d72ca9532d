"""
Rigid-body dynamics of serial chains, written once over scalars.

* :mod:`.spatial`: 3-vectors and 3×3 matrices as tuples, a joint's geometry.
* :mod:`.rnea`: the recursive Newton-Euler algorithm (Siciliano §7.5).
* :mod:`.composite`: B(q) and G(q) from composite rigid bodies.
* :mod:`.kernels`: the traced kernels of one chain and their evaluation
  (:class:`~.kernels.InverseDynamics`, :class:`~.kernels.Dynamics`).
* :mod:`.kinematics`: forward kinematics and geometric Jacobians.
* :mod:`.wrench`: the joint effort of a wrench on a link.
"""
