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
Let the Jazzy venv use the non-ROS packages of the main venv (torch is 5.6 GB) instead of copies.

Run with the main venv's python (``make test-jazzy`` does)::

    .venv/bin/python test/jazzy/share_venv.py requirements-common.txt .venv-jazzy

It takes the distributions that requirements-common.txt names and everything they require,
as installed in the running (main) venv, leaving out pip, setuptools, wheel and anything ROS
(``ros-*`` distributions and those that install a top-level name a ``ros-*`` one installs),
and writes into the Jazzy venv:

- ``main-venv-site/``: one symlink per top-level file or folder of those distributions (their
  ``.dist-info`` included, so that pip counts them as installed), and nothing else: the ROS
  packages of the main venv (Kilted), its pytest plugins and its ``.pth`` files stay out;
- ``lib/pythonX.Y/site-packages/zz-mcis-main-venv.pth``: that folder's path, a line that
  ``site`` appends to ``sys.path`` after the Jazzy venv's own site-packages, which so come
  first;
- ``main-venv-constraints.txt``: ``name==version`` of each shared distribution, for
  ``pip install -c``: pip then never replaces one (an upgrade would delete files of the main
  venv through the links) and fails instead.

Run again, it replaces all three. test/jazzy/check_env.py checks the result.
"""

from importlib import metadata
import os
from pathlib import Path
import shutil
import sys

try:
    from packaging.requirements import Requirement
    from packaging.utils import canonicalize_name
except ImportError:  # pragma: no cover - pip always has a copy
    from pip._vendor.packaging.requirements import Requirement
    from pip._vendor.packaging.utils import canonicalize_name

SHARED_DIR = 'main-venv-site'
PTH_NAME = 'zz-mcis-main-venv.pth'
CONSTRAINTS = 'main-venv-constraints.txt'
NEVER_SHARED = {'pip', 'setuptools', 'wheel'}


def read_requirements(path: Path):
    """Return the requirements of a pip requirements file (no options, no ``-r``)."""
    reqs = []
    for line in path.read_text().splitlines():
        line = line.split('#', 1)[0].strip()
        if not line:
            continue
        if line.startswith('-'):
            raise SystemExit(f'{path}: options are not supported here: {line}')
        reqs.append(Requirement(line))
    return reqs


def top_levels(dist):
    """Return the top-level names a distribution installs into site-packages."""
    if dist.files is None:
        raise SystemExit(f'{dist.metadata["Name"]}: no RECORD, cannot tell its files')
    names = set()
    for f in dist.files:
        first = f.parts[0]
        if first in ('..', '__pycache__') or os.path.isabs(first):
            continue
        names.add(first)
    return names


def ros_top_levels():
    """Return the top-level names that the ``ros-*`` distributions of this venv install."""
    names = set()
    for dist in metadata.distributions():
        name = canonicalize_name(dist.metadata['Name'] or '')
        if name.startswith('ros-') and dist.files is not None:
            names |= top_levels(dist)
    return names


def closure(reqs):
    """Return {canonical name: distribution} for reqs and everything they require."""
    found = {}
    todo = [(r, ('',)) for r in reqs]
    while todo:
        req, extras = todo.pop()
        if req.marker is not None and not any(
                req.marker.evaluate({'extra': e}) for e in extras):
            continue
        name = canonicalize_name(req.name)
        if name in NEVER_SHARED or name in found:
            continue
        if name.startswith('ros-'):
            raise SystemExit(f'{req}: a ROS distribution; it has no place in a shared file')
        try:
            dist = metadata.distribution(req.name)
        except metadata.PackageNotFoundError:
            raise SystemExit(f'{req.name} is not installed in {sys.prefix}: run `make setup`')
        if not req.specifier.contains(dist.version, prereleases=True):
            raise SystemExit(f'{req.name} {dist.version} in {sys.prefix} does not match {req}: '
                             'run `make setup`')
        found[name] = dist
        sub_extras = ('',) + tuple(sorted(req.extras))
        todo.extend((Requirement(r), sub_extras) for r in dist.requires or ())
    return found


def main(argv):
    """Write the shared folder, the .pth file and the constraints into the Jazzy venv."""
    if len(argv) != 3:
        raise SystemExit('usage: share_venv.py REQUIREMENTS_FILE JAZZY_VENV')
    req_file, venv = Path(argv[1]), Path(argv[2]).resolve()
    site = venv / 'lib' / f'python{sys.version_info[0]}.{sys.version_info[1]}' / 'site-packages'
    if not site.is_dir():
        raise SystemExit(f'{site} not found: {venv} is no venv of Python '
                         f'{sys.version_info[0]}.{sys.version_info[1]}, as the main venv is')
    dists = closure(read_requirements(req_file))
    ros_names = ros_top_levels()
    shared = venv / SHARED_DIR
    if shared.is_symlink() or shared.is_file():
        shared.unlink()
    elif shared.exists():
        shutil.rmtree(shared)
    shared.mkdir()
    linked = set()
    for name, dist in sorted(dists.items()):
        clash = top_levels(dist) & ros_names
        if clash:
            raise SystemExit(f'{name} installs {sorted(clash)}, as a ROS distribution does')
        for top in sorted(top_levels(dist) - linked):
            target = Path(dist.locate_file(top))
            if target.exists():
                (shared / top).symlink_to(target)
                linked.add(top)
    (site / PTH_NAME).write_text(f'{shared}\n')
    (venv / CONSTRAINTS).write_text(
        ''.join(f'{dist.metadata["Name"]}=={dist.version}\n'
                for _, dist in sorted(dists.items())))
    print(f'share_venv: {len(dists)} distributions ({len(linked)} top-level entries) of '
          f'{sys.prefix} shared into {shared}')


if __name__ == '__main__':
    main(sys.argv)
