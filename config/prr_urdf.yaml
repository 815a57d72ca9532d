# The PRR arm of config/prr.yaml, read from its URDF (urdf/prr.urdf, installed
# into share/prr_dynamics_ros/urdf/): the same torques, from the URDF's joints
# joint1, joint2, joint3.  A ROS 2 params file for the node
# (--ros-args --params-file) and the offline tools (--config).
# Any serial robot works the same way: set urdf_file (a path, or a
# package://PACKAGE/PATH URI resolved in the package's share directory) or
# robot_description (the URDF XML text); the PRR parameters are then ignored.
inverse_dynamics:
  ros__parameters:
    urdf_file: package://prr_dynamics_ros/urdf/prr.urdf
    # The chain from root_link to tip_link ('' = the URDF's root, and the end of
    # its only branch of moving joints).
    root_link: ''
    tip_link: ''
    # Moving joints to lock at 0 (e.g. gripper fingers), as [name, ...].
    fixed_joints: []
    # Gravity in the URDF root link's frame [m/s^2].  URDF has none; the PRR's
    # is in the plane of the arm, along +x of base_link (see urdf/prr.urdf).
    urdf_gravity: [-9.81, 0.0, 0.0]
