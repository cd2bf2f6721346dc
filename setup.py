# Copyright 2026 The mcis_ros authors
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""ament_python package definition of mcis_ros."""

from glob import glob
import os

from setuptools import find_packages, setup

package_name = 'mcis_ros'


def share(folder, pattern='*'):
    """(install dir, files) for one folder of data files installed under share/<pkg>."""
    files = sorted(f for f in glob(os.path.join(folder, pattern)) if os.path.isfile(f))
    target = folder.replace(os.path.join('mcis_ros', 'assets') + os.sep, '')
    return (os.path.join('share', package_name, target), files)


setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        share('launch', '*.launch.py'),
        share('config', '*.yaml'),
        share('config', '*.xml'),
        share('rviz', '*.rviz'),
        share(os.path.join('mcis_ros', 'assets', 'data')),
        share(os.path.join('mcis_ros', 'assets', 'weights')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='mcis_ros maintainers',
    maintainer_email='maintainers@mcis-ros.invalid',
    description='Live multi-character interaction synthesis as a ROS 2 node graph.',
    license='Apache-2.0',
    extras_require={'test': ['pytest'], 'onnx': ['onnxruntime', 'onnx']},
    entry_points={
        'console_scripts': [
            'mcis = mcis_ros.cli.main:main',
            'synthesis = mcis_ros.nodes.synthesis:main',
            'planner = mcis_ros.nodes.planner:main',
            'clustering = mcis_ros.nodes.clustering:main',
            'visualizer = mcis_ros.nodes.visualizer:main',
        ],
    },
)
