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
``colcon build`` would install the right files.

colcon's ament_python build (colcon-core ``PythonBuildTask``, non-symlink install) runs this
one command in the package's source folder, with the install's site-packages on
``PYTHONPATH``::

    python setup.py egg_info --egg-base <build> build --build-base <build>/build
        install --prefix <install> --record <build>/install.log
        --single-version-externally-managed

The test runs exactly that on a copy of the tracked files (so nothing is written into the
checkout), then checks the share/ and lib/ layout and that the installed package finds its
shipped data in the install's share/ folder.
"""

import filecmp
import os
from pathlib import Path
import shutil
import subprocess
import sys
import sysconfig

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = 'mcis_ros'


def _tracked_files():
    try:
        out = subprocess.run(['git', '-C', str(ROOT), 'ls-files', '-z'], check=True,
                             capture_output=True, timeout=60).stdout
    except (OSError, subprocess.SubprocessError):
        pytest.skip('not a git checkout (git ls-files failed)')
    files = [f for f in out.decode().split('\0') if f]
    return [f for f in files if (ROOT / f).is_file()]


@pytest.fixture(scope='module')
def installed(tmp_path_factory):
    """Install a copy of the tracked tree the way colcon does; return its folders and files."""
    base = tmp_path_factory.mktemp('colcon')
    src, build, prefix = base / 'src' / PKG, base / 'build' / PKG, base / 'install' / PKG
    tracked = _tracked_files()
    for rel in tracked:
        (src / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / rel, src / rel)
    build.mkdir(parents=True)
    # As colcon: the install's Python lib folder exists and is on PYTHONPATH.
    python_lib = Path(sysconfig.get_path('purelib', vars={'base': str(prefix),
                                                          'platbase': str(prefix)}))
    python_lib.mkdir(parents=True)
    env = {k: v for k, v in os.environ.items() if k != 'MCIS_ROS_SHARE'}
    env['PYTHONPATH'] = str(python_lib)
    cmd = [sys.executable, 'setup.py',
           'egg_info', '--egg-base', os.path.relpath(build, src),
           'build', '--build-base', str(build / 'build'),
           'install', '--prefix', str(prefix), '--record', str(build / 'install.log'),
           '--single-version-externally-managed']
    proc = subprocess.run(cmd, cwd=src, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    # Nothing was written into the source copy (colcon keeps the source space clean).
    assert sorted(str(p.relative_to(src)) for p in src.rglob('*') if p.is_file()) == \
        sorted(tracked)
    return src, prefix, build, tracked


def _site_packages(prefix):
    found = sorted(prefix.glob(f'lib/python*/*-packages/{PKG}/__init__.py'))
    assert len(found) == 1, found
    return found[0].parents[1]


def test_share_files_are_installed(installed):
    src, prefix, _, tracked = installed
    share = prefix / 'share' / PKG
    assert filecmp.cmp(share / 'package.xml', src / 'package.xml', shallow=False)
    marker = prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / PKG
    assert marker.is_file()
    for name in ('salsa_v1.npz', 'salsa_split.json'):
        assert filecmp.cmp(share / 'data' / name, src / PKG / 'assets' / 'data' / name,
                           shallow=False), name
    # Every shipped weight, config, launch and RViz file of the repo, under share/mcis_ros.
    expected = {}
    for rel in tracked:
        p = Path(rel)
        if p.parts[:3] == (PKG, 'assets', 'weights') and len(p.parts) == 4:
            expected[rel] = share / 'weights' / p.name
        elif len(p.parts) == 2 and (
                (p.parts[0] == 'config' and p.suffix == '.yaml')
                or (p.parts[0] == 'launch' and p.name.endswith('.launch.py'))
                or (p.parts[0] == 'rviz' and p.suffix == '.rviz')):
            expected[rel] = share / p
    for rel, target in expected.items():
        assert target.is_file(), f'{rel} is not installed as {target}'
        assert filecmp.cmp(target, src / rel, shallow=False), rel
    # The package's Python modules are installed, its assets only under share/.
    site = _site_packages(prefix)
    for rel in tracked:
        if rel.startswith(f'{PKG}/') and rel.endswith('.py'):
            assert (site / rel).is_file(), rel
    assert not (site / PKG / 'assets').exists()


def test_console_script_is_in_lib_pkg(installed):
    _, prefix, build, _ = installed
    script = prefix / 'lib' / PKG / 'mcis'  # setup.cfg: install_scripts=$base/lib/mcis_ros
    assert script.is_file() and os.access(script, os.X_OK)
    text = script.read_text()
    assert text.startswith(f'#!{sys.executable}') and "'console_scripts', 'mcis'" in text
    assert not (prefix / 'bin').exists()
    record = (build / 'install.log').read_text().splitlines()
    assert str(script) in record
    assert str(prefix / 'share' / PKG / 'data' / 'salsa_v1.npz') in record
    # The node executables that `ros2 run` / `ros2 launch` look for in lib/<pkg>.
    for node in ('synthesis', 'planner', 'clustering', 'visualizer'):
        exe = prefix / 'lib' / PKG / node
        assert exe.is_file() and os.access(exe, os.X_OK), node
        assert f"'console_scripts', '{node}'" in exe.read_text()


def test_console_script_entry_point_resolves_to_the_install(installed, tmp_path):
    """The script looks ``mcis`` up in the installed distribution's entry points."""
    _, prefix, _, _ = installed
    site = _site_packages(prefix)
    env = {k: v for k, v in os.environ.items() if k != 'MCIS_ROS_SHARE'}
    env['PYTHONPATH'] = str(site)
    code = ('from importlib.metadata import distribution; d = distribution("mcis_ros"); '
            '[ep] = [e for e in d.entry_points '
            'if e.group == "console_scripts" and e.name == "mcis"]; '
            'print(ep.name, ep.value, ep.load().__code__.co_filename)')
    proc = subprocess.run([sys.executable, '-c', code], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    name, value, filename = proc.stdout.split()
    assert (name, value) == ('mcis', 'mcis_ros.cli.main:main')
    assert Path(filename) == site / PKG / 'cli' / 'main.py'


def test_installed_package_finds_its_share_copy(installed, tmp_path):
    _, prefix, _, _ = installed
    site = _site_packages(prefix)
    env = {k: v for k, v in os.environ.items() if k != 'MCIS_ROS_SHARE'}
    env['PYTHONPATH'] = str(site)
    code = ('import mcis_ros, mcis_ros.core.paths as p; print(mcis_ros.__file__); '
            "print(p.find('data/salsa_v1.npz')); print(p.find('data/salsa_split.json'))")
    proc = subprocess.run([sys.executable, '-c', code], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    module, data, split = proc.stdout.split()
    assert Path(module) == site / PKG / '__init__.py'  # the installed copy, not the checkout
    share = prefix / 'share' / PKG / 'data'
    assert Path(data) == share / 'salsa_v1.npz'
    assert Path(split) == share / 'salsa_split.json'


def test_launch_file_sets_the_same_dds_transport_as_mcis_scene():
    # The launch file cannot import mcis_ros.ros (it imports only launch and launch_ros), so
    # it repeats the transport environment: both ways of starting the graph must agree.
    import ast
    from mcis_ros.ros.qos import FAST_DDS_2_DISTROS, PROFILES_VARIABLES, TRANSPORT_ENV
    tree = ast.parse((ROOT / 'launch' / 'scene.launch.py').read_text())

    def launch_value(name):
        return [ast.literal_eval(node.value) for node in ast.walk(tree)
                if isinstance(node, ast.Assign) and any(
                    isinstance(t, ast.Name) and t.id == name for t in node.targets)]
    values = launch_value('TRANSPORT_ENV')
    assert values == [TRANSPORT_ENV]
    # and which Fast DDS reads which variable (the launch file picks it the same way)
    assert launch_value('FAST_DDS_2_DISTROS') == [FAST_DDS_2_DISTROS]
    assert launch_value('PROFILES_VARIABLES') == [PROFILES_VARIABLES]


def test_test_modules_have_unique_names():
    # pytest imports test files by basename (rootdir-relative, no packages): two of a name in
    # different folders stop the whole collection with "import file mismatch".
    names = {}
    for path in sorted((ROOT / 'test').rglob('test_*.py')):
        names.setdefault(path.name, []).append(str(path.relative_to(ROOT)))
    assert not {n: p for n, p in names.items() if len(p) > 1}
