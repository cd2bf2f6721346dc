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
Check that the Jazzy venv runs the Jazzy ROS wheels only: ``.venv-jazzy/bin/python check_env.py``.

``make test-jazzy`` runs it before the tests. It imports rclpy, its C extension, the message
packages, rmw_fastrtps_cpp (through a node with a publisher and a subscription in a private
context), every module of mcis_ros.ros and mcis_ros.nodes and torch, then fails, naming each
offender, if:

- ``sys.path`` has the venv's own site-packages after the shared folder of the main venv
  (test/jazzy/share_venv.py), or anything of the main venv other than that folder;
- a loaded Python module comes from the main venv other than through the shared folder, or a
  ROS one (rclpy, rcl_interfaces, sensor_msgs, ...) from the shared folder;
- a shared library in /proc/self/maps is a file of the main venv that the shared folder does
  not link (its ``lib/``, where the Kilted ROS libraries are, or a ROS package), or one of
  librcl, librmw, librmw_fastrtps_cpp, libfastrtps, the rclpy extension is not a file of this
  venv (ros-jazzy-rmw-fastrtps-cpp links Fast DDS 2, as libfastrtps; Kilted's is libfastdds).

It prints the rclpy version and where it came from.
"""

from importlib import import_module, metadata
import os
from pathlib import Path
import pkgutil
import sys

SHARED_DIR = 'main-venv-site'
ROS_MODULES = (
    'rclpy', 'rclpy.impl.implementation_singleton', 'rclpy.executors', 'rclpy.serialization',
    'rcl_interfaces.msg', 'builtin_interfaces.msg', 'sensor_msgs.msg', 'visualization_msgs.msg',
    'trajectory_msgs.msg', 'geometry_msgs.msg', 'std_msgs.msg', 'std_srvs.srv',
    'diagnostic_msgs.msg', 'ament_index_python')
# Loaded libraries that must be files of this venv: (name prefix, what it is).
REQUIRED_LIBS = (
    ('_rclpy_pybind11', 'the rclpy C extension'), ('librcl.so', 'rcl'), ('librmw.so', 'rmw'),
    ('librmw_fastrtps_cpp.so', 'rmw_fastrtps_cpp'), ('libfastrtps.so', 'Fast DDS 2'),
    ('librcutils.so', 'rcutils'), ('libsensor_msgs__rosidl_typesupport_fastrtps_c',
                                   'the sensor_msgs type support'))


def real(path) -> str:
    """Return the resolved path as a string."""
    return os.path.realpath(path)


def under(path: str, folder: str) -> bool:
    """Return whether path is folder or inside it (both as given, not resolved)."""
    return path == folder or path.startswith(folder.rstrip(os.sep) + os.sep)


def main_venv_site(shared: Path) -> str:
    """Return the resolved site-packages of the main venv that the shared folder links into."""
    parents = {os.path.dirname(real(p)) for p in shared.iterdir()}
    if len(parents) != 1:
        raise SystemExit(f'check_env: {shared} links into {sorted(parents)}, not one folder')
    return parents.pop()


def exercise_ros() -> None:
    """Load rmw_fastrtps_cpp and the type supports: a node, a publisher, a subscription."""
    import rclpy
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import JointState

    context = rclpy.Context()
    rclpy.init(args=[], context=context)
    try:
        node = rclpy.create_node('mcis_check_env', context=context)
        node.create_publisher(JointState, 'check_env/joint_states', 1)
        node.create_subscription(JointState, 'check_env/joint_states', lambda m: None, 1)
        msg = JointState(name=['a'], position=[1.0])
        assert deserialize_message(serialize_message(msg), JointState) == msg
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)


def main() -> int:
    """Import, exercise, check; print the findings; return the exit code."""
    prefix = sys.prefix
    site = os.path.join(prefix, 'lib', f'python{sys.version_info[0]}.{sys.version_info[1]}',
                        'site-packages')
    shared = Path(prefix) / SHARED_DIR
    if not shared.is_dir():
        raise SystemExit(f'check_env: {shared} not found: run from the Jazzy venv, after '
                         'test/jazzy/share_venv.py')
    main_site = main_venv_site(shared)
    main_prefix = real(Path(main_site).parents[2])
    shared_names = {p.name for p in shared.iterdir()}
    problems = []

    for name in ROS_MODULES:
        import_module(name)
    exercise_ros()
    for package in ('mcis_ros.ros', 'mcis_ros.nodes'):
        for info in pkgutil.walk_packages(import_module(package).__path__, package + '.'):
            import_module(info.name)
    import torch

    sys_path = [p for p in sys.path if p]
    if site not in sys_path or str(shared) not in sys_path:
        problems.append(f'sys.path lacks {site} or {shared}: {sys_path}')
    elif sys_path.index(site) > sys_path.index(str(shared)):
        problems.append(f'sys.path has {shared} before {site}')
    for p in sys_path:
        if under(real(p), main_prefix) and p != str(shared):
            problems.append(f'sys.path has {p}, of the main venv')

    ros_tops = {n.split('.')[0] for n in ROS_MODULES}
    for name, module in sorted(sys.modules.items()):
        file = getattr(module, '__file__', None)
        if not file:
            continue
        top = name.split('.')[0]
        if top in ros_tops and not under(file, site):
            problems.append(f'module {name} is {file}, not in {site}')
        elif under(real(file), main_prefix) and not under(file, str(shared)):
            problems.append(f'module {name} is {file}, of the main venv')

    libs = set()
    with open('/proc/self/maps') as maps:
        for line in maps:
            fields = line.split(maxsplit=5)
            if len(fields) == 6 and '.so' in os.path.basename(fields[5]):
                libs.add(fields[5].strip())
    for lib in sorted(libs):
        if under(lib, main_site):
            if os.path.relpath(lib, main_site).split(os.sep)[0] not in shared_names:
                problems.append(f'library {lib}: of the main venv, not shared')
        elif under(lib, main_prefix):
            problems.append(f'library {lib}: of the main venv (its ROS libraries)')
    own_prefix = real(prefix)
    for stem, what in REQUIRED_LIBS:
        hits = [lib for lib in libs if os.path.basename(lib).startswith(stem)]
        if not hits:
            problems.append(f'{what} ({stem}*) is not loaded')
        problems.extend(f'{what} is {lib}, not of {prefix}'
                        for lib in hits if not under(lib, own_prefix))

    import rclpy
    ros_libs = sum(under(lib, own_prefix) for lib in libs)
    print(f'check_env: rclpy {metadata.version("ros-rclpy")} (ROS 2 Jazzy wheel '
          f'ros-jazzy-rclpy {metadata.version("ros-jazzy-rclpy")}) from '
          f'{os.path.dirname(rclpy.__file__)}; {ros_libs} shared libraries loaded from '
          f'{prefix}; torch {torch.__version__} from {os.path.dirname(torch.__file__)}')
    for problem in problems:
        print(f'check_env: FAIL: {problem}')
    return 1 if problems else 0


if __name__ == '__main__':
    sys.exit(main())
