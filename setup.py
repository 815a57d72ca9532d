from glob import glob

from setuptools import find_packages, setup

package_name = 'prr_dynamics_ros'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'benchmarks']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
        ('share/' + package_name + '/urdf', glob('urdf/*.urdf')),
        ('share/' + package_name + '/launch', glob('launch/*.launch.py')
         + glob('launch/*.launch.xml')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='prr_dynamics_ros maintainers',
    maintainer_email='maintainers@prr-dynamics.example.org',
    description='Inverse dynamics of a PRR arm and other serial chains for ROS 2',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'dynamics_table = prr_dynamics_ros.entry:dynamics_table',
            'inverse_dynamics_node = prr_dynamics_ros.entry:inverse_dynamics_node',
            'trajectory_publisher = prr_dynamics_ros.entry:trajectory_publisher',
            'process_bag = prr_dynamics_ros.entry:process_bag',
            'plot_dynamics = prr_dynamics_ros.entry:plot_dynamics',
            'symbolic = prr_dynamics_ros.entry:symbolic',
            'compare_effort = prr_dynamics_ros.entry:compare_effort',
            'identify_friction = prr_dynamics_ros.entry:identify_friction',
            'identify_dynamics = prr_dynamics_ros.entry:identify_dynamics',
            'excitation_trajectory = prr_dynamics_ros.entry:excitation_trajectory',
            'identify_payload = prr_dynamics_ros.entry:identify_payload',
            'repair_bag = prr_dynamics_ros.entry:repair_bag',
        ],
    },
)
