# Parameters of the PRR arm of the RNEA course report (SI units).
# A ROS 2 params file: the node takes it with --ros-args --params-file, and
# the offline tools read the same file (--config).  Frames: doc/model.md.
inverse_dynamics:
  ros__parameters:
    # Joint names in the order [d1 (prismatic), theta2, theta3].
    joint_names: [joint1, joint2, joint3]
    # Gravity in frame 0 [m/s^2]: in the plane of the arm, along +x1.
    gravity: [-9.81, 0.0, 0.0]
    # Per link: length a_i [m], COM distance lc_i from the link's proximal
    # joint [m], mass m_i [kg], inertia about the COM in the link frame
    # [kg m^2] as [ixx, ixy, ixz, iyy, iyz, izz] (one number = isotropic).
    # a1 and lc1 do not change any torque: link 1 only translates.
    link1:
      length: 1.0
      com_distance: 0.5
      mass: 50.0
      inertia: [10.0, 0.0, 0.0, 10.0, 0.0, 10.0]
    link2:
      length: 1.0
      com_distance: 0.5
      mass: 50.0
      inertia: [10.0, 0.0, 0.0, 10.0, 0.0, 10.0]
    link3:
      length: 1.0
      com_distance: 0.5
      mass: 50.0
      inertia: [10.0, 0.0, 0.0, 10.0, 0.0, 10.0]
    # Per-joint friction, zero by default: viscous [N s/m, N m s/rad],
    # Coulomb [N, N m] and a constant offset [N, N m]; returned as its own
    # "friction" term, viscous*qd + coulomb*sign(qd) + offset.
    friction:
      viscous: [0.0, 0.0, 0.0]
      coulomb: [0.0, 0.0, 0.0]
      offset: [0.0, 0.0, 0.0]
