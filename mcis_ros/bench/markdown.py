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


"""Pieces of the generated documents: tables, hand-written sections kept, paths shown."""

from pathlib import Path
from typing import Dict, List, Sequence


def md_table(rows: Sequence[Dict[str, object]], cols: List[str]) -> str:
    """Return a Markdown table of ``cols`` of ``rows`` (floats to 4 significant digits)."""
    def fmt(v):
        return f'{v:.4g}' if isinstance(v, float) else str(v)
    out = ['| ' + ' | '.join(cols) + ' |', '|' + '---|' * len(cols)]
    out += ['| ' + ' | '.join(fmt(r.get(c)) for c in cols) + ' |' for r in rows]
    return '\n'.join(out)


def preserved_section(path: Path, heading: str) -> str:
    """Return a hand-written section (heading to the end) of an existing document, if any."""
    if not path.is_file():
        return f'\n{heading}\n\n(to be written after looking at the renders)\n'
    text = path.read_text()
    at = text.find(heading)
    return '\n' + text[at:] if at >= 0 else f'\n{heading}\n\n(to be written)\n'


def replace_section(path: Path, heading: str, body: str) -> None:
    """
    Replace a section of ``path`` by ``body`` (which starts with ``heading``).

    The section runs from the line ``heading`` to the next heading of its level or the end;
    ``body`` is appended where there is none.
    """
    text = Path(path).read_text() if Path(path).is_file() else ''
    level = heading.split(' ', 1)[0] + ' '
    lines = text.splitlines(keepends=True)
    start = next((i for i, line in enumerate(lines) if line.rstrip('\n') == heading), None)
    if start is None:
        Path(path).write_text(text.rstrip('\n') + ('\n\n' if text else '') + body)
        return
    end = next((i for i in range(start + 1, len(lines)) if lines[i].startswith(level)),
               len(lines))
    rest = ''.join(lines[end:])
    Path(path).write_text(''.join(lines[:start]) + body + ('\n' + rest if rest else ''))


def display_path(path) -> str:
    """Return ``path`` as written in generated documents: relative, never machine-specific."""
    p = Path(path).resolve()
    package_root = Path(__file__).resolve().parents[2]  # the folder holding mcis_ros/
    for base in (Path.cwd().resolve(), package_root):
        try:
            return str(p.relative_to(base))
        except ValueError:
            continue
    return p.name
