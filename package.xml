<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>prr_dynamics_ros</name>
  <version>0.1.0</version>
  <description>
    Inverse dynamics (recursive Newton-Euler) of a PRR robot arm and other serial
    chains, live from sensor_msgs/JointState and offline from rosbag2 bags: joint
    torques and their inertia, Coriolis/centrifugal and gravity terms, and the mass matrix.
  </description>
  <maintainer email="maintainers@prr-dynamics.example.org">prr_dynamics_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-sympy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <!-- rosbags (bag reading and writing) comes from PyPI: pip install rosbags; with
       ruamel.yaml.clib, its metadata.yaml is written by the C emitter (faster) -->
  <!-- pyarrow (Parquet output) comes from PyPI: pip install pyarrow; optional for clusters:
       pip install "dask[distributed]" (process_bag with a Dask scheduler) -->
  <!-- A C compiler (cc: gcc or clang, as any ROS workspace builds with; optional) compiles
       the dynamics kernels at run time; without one the numpy kernels run -->

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>rosgraph_msgs</test_depend>
  <!-- The independent oracles of the tests (also on PyPI: pin, example-robot-data) -->
  <test_depend>pinocchio</test_depend>
  <test_depend>example-robot-data</test_depend>
  <!-- MuJoCo, the ground truth of the estimators' tests (from pip through rosdep; on Noble
       rosdep needs PIP_BREAK_SYSTEM_PACKAGES=1), and pandas to read the Parquet back -->
  <test_depend>python3-mujoco-pip</test_depend>
  <test_depend>python3-pandas</test_depend>
  <!-- Also for the tests, without a rosdep key: pip install "dask[distributed]==2026.8.0"
       (process_bag with a Dask scheduler) and pyarrow==26.0.1 (above; README) -->

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
