"""
The command-line programs (``ros2 run prr_dynamics_ros <tool>``), one module each.

``process_bag`` (:mod:`.bag_processing`, many bags: :mod:`.fleet`),
``plot_dynamics``, ``compare_effort``, ``identify_friction``,
``excitation_trajectory``, ``symbolic``, ``dynamics_table`` and the demo;
:mod:`.cli` holds what they share (the robot options, errors, stop signals,
staged outputs).
"""
