"""ament_python package definition for asagao_ros."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'asagao_ros'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'bench']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/params', glob('params/*.yaml')),
        ('share/' + PACKAGE + '/msg_docs', glob('msg_docs/*.md') + glob('msg_docs/*.json')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='asagao_ros developers',
    maintainer_email='asagao@example.com',
    description='Morning glory fading simulation (mass-spring) for ROS 2 and Foxglove.',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'asagao_sim = asagao_ros.simulator_node:main',
            'asagao_recorder = asagao_ros.recorder_node:main',
            'asagao_render = asagao_ros.render:main',
            'asagao_foxglove = asagao_ros.foxglove_bridge:main',
        ],
    },
)
