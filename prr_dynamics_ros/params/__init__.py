"""
Parameters: the params files, the robot they describe, and the node's settings.

What the node and the offline tools share about configuration, without ROS
imports (the ament index only to find installed files):

* :mod:`.files`: ROS 2 params files, and this package's files.
* :mod:`.values`: checks of parameter values.
* :mod:`.prr`: the PRR's parameters.
* :mod:`.robot`: the robot a parameter set describes (PRR or URDF, payload,
  friction), :func:`~.robot.load_robot` and :func:`~.robot.load_urdf`.
* :mod:`.node`: the node's own settings and their defaults.
"""
