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
No import cycle between any two modules of mcis_ros, function-level imports included.

The graph has an edge from a module to every mcis_ros module it names in an ``import`` or
``from ... import`` anywhere in its source (module level, function bodies, branches),
resolved to the module itself where the imported name is a submodule, else to the package.
"""

import ast
from pathlib import Path
from typing import Dict, List, Optional, Set

PACKAGE_ROOT = Path(__file__).resolve().parents[1] / 'mcis_ros'


def module_names(root: Path) -> Dict[str, Path]:
    """Return {dotted module name: file} of every .py under the package folder ``root``."""
    out = {}
    for path in sorted(root.rglob('*.py')):
        parts = (root.name,) + path.relative_to(root).with_suffix('').parts
        if parts[-1] == '__init__':
            parts = parts[:-1]
        out['.'.join(parts)] = path
    return out


def _resolve(name: str, modules: Dict[str, Path]) -> Optional[str]:
    """Return the longest prefix of ``name`` that is a module of the package, if any."""
    parts = name.split('.')
    for n in range(len(parts), 0, -1):
        candidate = '.'.join(parts[:n])
        if candidate in modules:
            return candidate
    return None


def import_graph(root: Path) -> Dict[str, Set[str]]:
    """Return {module: modules of the package it imports} for the package folder ``root``."""
    modules = module_names(root)
    graph: Dict[str, Set[str]] = {m: set() for m in modules}
    for name, path in modules.items():
        is_package = path.name == '__init__.py'
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            targets: List[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ''
                if node.level:  # relative: from the module's own package upwards
                    package = name.split('.') if is_package else name.split('.')[:-1]
                    package = package[:len(package) - (node.level - 1)]
                    base = '.'.join(package + ([base] if base else []))
                targets = [f'{base}.{a.name}' for a in node.names]
            for target in targets:
                found = _resolve(target, modules)
                if found is not None and found != name:
                    graph[name].add(found)
    return graph


def find_cycle(graph: Dict[str, Set[str]]) -> Optional[List[str]]:
    """Return one import cycle as [a, b, ..., a], or None if the graph has none."""
    state: Dict[str, int] = {}  # 1: on the current path, 2: done
    path: List[str] = []

    def visit(node: str) -> Optional[List[str]]:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return path[path.index(nxt):] + [nxt]
            if nxt not in state:
                found = visit(nxt)
                if found:
                    return found
        path.pop()
        state[node] = 2
        return None

    for start in sorted(graph):
        if start not in state:
            found = visit(start)
            if found:
                return found
    return None


def test_mcis_ros_has_no_import_cycle():
    graph = import_graph(PACKAGE_ROOT)
    assert len(graph) > 50 and any(graph.values())  # the walk found the package
    cycle = find_cycle(graph)
    assert cycle is None, 'import cycle: ' + ' -> '.join(cycle)


def test_a_cycle_through_a_function_level_import_is_found(tmp_path):
    pkg = tmp_path / 'pkg'
    (pkg / 'sub').mkdir(parents=True)
    (pkg / '__init__.py').write_text('')
    (pkg / 'sub' / '__init__.py').write_text('')
    (pkg / 'a.py').write_text('from pkg.sub import b\n')
    (pkg / 'sub' / 'b.py').write_text('from . import c\n')
    (pkg / 'sub' / 'c.py').write_text('def f():\n    import pkg.a\n    return pkg.a\n')
    (pkg / 'd.py').write_text('import os\nfrom pkg import a\n')
    graph = import_graph(pkg)
    assert graph['pkg.a'] == {'pkg.sub.b'} and graph['pkg.sub.b'] == {'pkg.sub.c'}
    assert graph['pkg.d'] == {'pkg.a'}
    assert find_cycle(graph) == ['pkg.a', 'pkg.sub.b', 'pkg.sub.c', 'pkg.a']
    (pkg / 'sub' / 'c.py').write_text('import os\n')  # the back edge gone: no cycle
    assert find_cycle(import_graph(pkg)) is None
