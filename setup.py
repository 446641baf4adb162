"""ament_python package setup for bayes_cad_ros."""

from glob import glob
import os

from setuptools import find_packages, setup

package_name = 'bayes_cad_ros'


def tree(src):
    """data_files entries installing every file under src into share/<pkg>/src."""
    out = {}
    for path in glob(os.path.join(src, '**', '*'), recursive=True):
        if os.path.isfile(path):
            out.setdefault(os.path.join('share', package_name, os.path.dirname(path)), []).append(path)
    return sorted(out.items())


setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml', 'LICENSE']),
        ('share/' + package_name + '/launch', glob('launch/*.launch.xml')),
    ] + tree('config') + tree('msg_examples'),
    install_requires=['setuptools'],
    # colcon test runs pytest only when the package declares it as a test dependency
    extras_require={'test': ['pytest', 'pytest-timeout']},
    zip_safe=True,
    maintainer='bayes_cad_ros maintainers',
    maintainer_email='maintainers@users.noreply.bayescadros.example',
    description='Bayesian CAD modeler for ROS 2: calibration and most-precise IK under uncertainty',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'bayes-cad = bayes_cad_ros.cli:main',
            'bayes_cad_node = bayes_cad_ros.ros.node:main',
        ],
    },
)
