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

"""
Launch the live scene: synthesis, clustering, planner and visualizer (and RViz).

Parameters come from one file (``params_file``, default ``share/mcis_ros/config/scene.yaml``);
the arguments ``characters``, ``seed``, ``fps``, ``model``, ``planner`` and
``use_learned_planner`` override it only when given (left empty, the file decides: defaults
live in one place). A node that dies is started again after ``respawn_delay`` seconds
(``respawn:=false`` to stop that); the synthesis node then resumes its scene from its resume
file. Every topic the nodes exchange can be remapped with
``<topic>_topic:=<name>`` (applied to all four nodes, so the graph stays connected).
Example::

    ros2 launch mcis_ros scene.launch.py characters:=6 rviz:=false
"""

import os

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

PACKAGE = 'mcis_ros'
NODES = ('synthesis', 'clustering', 'planner', 'visualizer')
# Topics shared by the nodes (relative to the namespace) -> launch argument remapping each.
REMAPPABLE = {
    'scene_state': 'scene_state_topic',
    'clusters': 'clusters_topic',
    'decisions': 'decisions_topic',
    'markers': 'markers_topic',
    'characters/tracked': 'tracked_topic',
    '/diagnostics': 'diagnostics_topic',
}
# Optional overrides: launch argument -> (node, parameter, type); empty means "from the file".
OVERRIDES = {
    'characters': (('synthesis', 'characters', int),),
    'seed': (('synthesis', 'seed', int), ('planner', 'seed', int)),
    'fps': (('synthesis', 'fps', float),),
    'model': (('synthesis', 'model', str),),
    'planner': (('planner', 'planner', str),),
}
BOOLEANS = {'true': True, 'false': False}
# The graph's DDS transport settings, as mcis_ros.ros.qos.TRANSPORT_ENV (a test keeps them
# equal): the participant profile config/fastdds.xml of the package's share folder (see
# there). A value set by the user wins.
TRANSPORT_ENV = {'FASTDDS_DEFAULT_PROFILES_FILE': 'config/fastdds.xml'}
# Fast DDS 2 (these distributions) reads the profile's file from the older variable.
FAST_DDS_2_DISTROS = ('humble', 'iron', 'jazzy')
PROFILES_VARIABLES = ('FASTDDS_DEFAULT_PROFILES_FILE', 'FASTRTPS_DEFAULT_PROFILES_FILE')


def _text(context, name):
    return LaunchConfiguration(name).perform(context).strip()


def _overrides(context):
    """Return ``{node: {parameter: value}}`` of the launch arguments that were given."""
    out = {node: {} for node in NODES}
    for arg, targets in OVERRIDES.items():
        text = _text(context, arg)
        if not text:
            continue
        for node, param, kind in targets:
            try:
                out[node][param] = kind(text)
            except ValueError:
                raise RuntimeError(f'launch argument {arg}:={text!r} is not a valid '
                                   f'{kind.__name__}') from None
    learned = _text(context, 'use_learned_planner').lower()
    if learned:
        if learned not in BOOLEANS:
            raise RuntimeError(f'use_learned_planner:={learned!r}: use true or false')
        out['planner']['policy'] = 'learned' if BOOLEANS[learned] else 'random'
    return out


def _nodes(context):
    """Build the four nodes (parameters: the file, then the given overrides)."""
    namespace = _text(context, 'namespace').strip('/')
    params_file = _text(context, 'params_file')
    remappings = [(topic, LaunchConfiguration(arg)) for topic, arg in REMAPPABLE.items()]
    overrides = _overrides(context)
    # The graph's DDS transport (see mcis_ros/ros/qos.py), unless the user chose one.
    transport = {}
    if os.environ.get('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp') == 'rmw_fastrtps_cpp':
        share = FindPackageShare(PACKAGE).perform(context)
        for key, value in TRANSPORT_ENV.items():
            if key == PROFILES_VARIABLES[0]:
                if any(name in os.environ for name in PROFILES_VARIABLES):
                    continue  # the user's profile
                key = PROFILES_VARIABLES[os.environ.get('ROS_DISTRO', '') in FAST_DDS_2_DISTROS]
            if key not in os.environ:
                transport[key] = os.path.join(share, value) if value.startswith('config/') \
                    else value
    respawn = _text(context, 'respawn').lower()
    if respawn not in BOOLEANS:
        raise RuntimeError(f'respawn:={respawn!r}: use true or false')
    try:
        delay = float(_text(context, 'respawn_delay'))
    except ValueError:
        delay = -1.0
    if not 0.0 <= delay <= 60.0:
        raise RuntimeError(f'respawn_delay:={_text(context, "respawn_delay")!r}: use a number '
                           'of seconds in [0, 60]')
    nodes = []
    for name in NODES:
        parameters = [params_file]
        if overrides[name]:
            parameters.append(overrides[name])
        # A node that dies is started again (launch logs it); a synthesis node goes on from
        # its resume file (resume_file) with the same characters, partners and clip counter.
        nodes.append(Node(
            package=PACKAGE, executable=name, name=name, namespace=namespace,
            parameters=parameters, remappings=remappings, output='screen',
            emulate_tty=True, additional_env=transport, respawn=BOOLEANS[respawn],
            respawn_delay=delay))
    return nodes


def generate_launch_description():
    """Declare the arguments; start the scene nodes and, with ``rviz:=true``, RViz."""
    share = FindPackageShare(PACKAGE)
    args = [
        DeclareLaunchArgument(
            'params_file', default_value=PathJoinSubstitution([share, 'config', 'scene.yaml']),
            description='ROS parameter file of all four nodes'),
        DeclareLaunchArgument('namespace', default_value='mcis',
                              description='namespace of the scene topics and services'),
        DeclareLaunchArgument('characters', default_value='',
                              description='real characters at start (empty: params_file)'),
        DeclareLaunchArgument('seed', default_value='',
                              description='seed of the scene and the random policy '
                                          '(empty: params_file)'),
        DeclareLaunchArgument('fps', default_value='',
                              description='joint-state rate, Hz; must equal the model frame '
                                          'rate (empty: params_file)'),
        DeclareLaunchArgument('model', default_value='',
                              description='model checkpoint stem (empty: params_file, whose '
                                          'default is the shipped model)'),
        DeclareLaunchArgument('planner', default_value='',
                              description='learned planner: a shipped name (mcis model '
                                          'planners) or a weights stem (empty: params_file, '
                                          'whose default is the shipped default planner)'),
        DeclareLaunchArgument('use_learned_planner', default_value='',
                              description='true: learned re-grouping policy, false: random '
                                          '(empty: params_file)'),
        DeclareLaunchArgument('respawn', default_value='true',
                              description='start a node that died again (the synthesis node '
                                          'resumes its scene from its resume file)'),
        DeclareLaunchArgument('respawn_delay', default_value='0.5',
                              description='seconds before a node that died is started again'),
        DeclareLaunchArgument('rviz', default_value='true', choices=['true', 'false'],
                              description='start RViz with share/mcis_ros/rviz/scene.rviz'),
    ]
    args += [DeclareLaunchArgument(arg, default_value=topic,
                                   description=f'remap the {topic} topic of every node')
             for topic, arg in REMAPPABLE.items()]
    rviz = Node(
        package='rviz2', executable='rviz2', name='rviz2', output='screen',
        arguments=['-d', PathJoinSubstitution([share, 'rviz', 'scene.rviz'])],
        condition=IfCondition(LaunchConfiguration('rviz')))
    return LaunchDescription(args + [OpaqueFunction(function=_nodes), rviz])
