from glob import glob

from setuptools import find_packages, setup

package_name = 'elbow_motor_program'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(include=[package_name, package_name + '.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', sorted(glob('config/*.yaml'))),
        ('share/' + package_name + '/launch', sorted(glob('launch/*.launch.py'))),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='elbow_motor_program maintainers',
    maintainer_email='maintainers@users.noreply.github.com',
    description='Minimal-effort elbow motor programs as ROS 2 nodes (Kang and co. 1994 model).',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'motor_program_server = elbow_motor_program.ros.motor_program_node:main',
            'spinal_plant = elbow_motor_program.ros.spinal_plant_node:main',
            'motor_program_recorder = elbow_motor_program.ros.recorder_node:main',
            'fes_stimulation = elbow_motor_program.ros.fes_stimulation_node:main',
            'fes_device = elbow_motor_program.ros.fes_device_node:main',
            'fes_device_emulator = elbow_motor_program.devices.emulator:main',
            'elbow-motor-program = elbow_motor_program.apps.cli:main',
        ],
        # The fixtures for users' launch-free integration tests (elbow_motor_program/testing.py).
        'pytest11': ['elbow_motor_program = elbow_motor_program.testing'],
    },
)
