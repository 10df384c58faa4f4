from glob import glob

from setuptools import find_packages, setup

package_name = 'sspg_ros'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
        ('share/' + package_name + '/config/robots', glob('config/robots/*.yaml')),
        ('share/' + package_name + '/launch', glob('launch/*.launch.py')),
        ('share/' + package_name + '/checkpoints/inverted_pendulum_sspg',
         glob('checkpoints/inverted_pendulum_sspg/*')),
        ('share/' + package_name + '/checkpoints/hopper_sspg_lite',
         glob('checkpoints/hopper_sspg_lite/*')),
        ('share/' + package_name + '/checkpoints/cartpole_balance_sspg_lite',
         glob('checkpoints/cartpole_balance_sspg_lite/*')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='sspg_ros maintainers',
    maintainer_email='maintainers@sspg-ros.invalid',
    description='SSPG (Policy Gradient With Serial Markov Chain Reasoning) for ROS 2.',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'sspg_train = sspg_ros.train:main',
            'policy_node = sspg_ros.entry_points:policy_node',
            'sim_bridge = sspg_ros.entry_points:sim_bridge',
            'recorder = sspg_ros.entry_points:recorder',
            'trainer_node = sspg_ros.entry_points:trainer_node',
            'player = sspg_ros.entry_points:player',
            'evaluate = sspg_ros.evaluate:main',
            'sspg_evaluate = sspg_ros.evaluate:main',
            'sspg_bag_recover = sspg_ros.data.bag.recover:main',
        ],
    },
)
