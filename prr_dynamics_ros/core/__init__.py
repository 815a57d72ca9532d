"""
The ROS-free core: robots, dynamics, generated kernels, estimation, effort, identification.

Subpackages, each importing only those before it in this list:

* :mod:`.robot`: what a robot is: serial chains, inertial parameters, the PRR, URDF.
* :mod:`.codegen`: scalar code traced once per robot, compiled to C when a compiler is there.
* :mod:`.dynamics`: RNEA, composite bodies, the regressor, the Coriolis matrix, kinematics.
* :mod:`.estimation`: q̇ and q̈ from sampled positions, offline and live.
* :mod:`.effort`: external torques, the momentum observer, collision detection.
* :mod:`.identification`: the robot's parameters from its own recordings.

And the modules that put them together: :mod:`.model` (:class:`~.model.RobotModel`),
:mod:`.live` (the node's per-sample pipeline), :mod:`.feedforward`, and
:mod:`.errors` (every error of the core).  Nothing here imports rclpy, ament or
any file format but URDF.
"""
