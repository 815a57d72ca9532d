"""
Thin ROS adapters: the rclpy nodes and what only they need.

* :mod:`.node`: ``inverse_dynamics_node``, around :mod:`prr_dynamics_ros.core.live`.
* :mod:`.trajectory_publisher`: the report's (or a file's) trajectory on ``joint_states``.
* :mod:`.parameters`: the node's parameter descriptions and their change at runtime.
* :mod:`.diagnostics`, :mod:`.effort_outputs`, :mod:`.feedforward`,
  :mod:`.wrench_input`, :mod:`.description`: the node's other inputs and outputs.
* :mod:`.callbacks`: callbacks that survive unexpected exceptions, the bounded input backlog.
* :mod:`.joint_trajectory`: one JointTrajectory for a controller (``excitation_trajectory``).
* :mod:`.shutdown`: stop signals; :mod:`.rclpy_adapter`: rclpy beyond its public API.
"""
