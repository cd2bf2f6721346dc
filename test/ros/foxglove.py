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
Read an MCAP recording with Foxglove's own decoding stack, in node (a helper of the tests).

:func:`foxglove_decode` installs ``FOXGLOVE_PACKAGES`` with npm once per test session into a
temporary folder outside the repository (removed at exit) and runs ``DECODE_JS`` there: it
reads the file with ``@mcap/core``'s stream reader (zstd chunks through
``@foxglove/wasm-zstd``), parses every channel's ``ros2msg`` schema with
``@foxglove/rosmsg`` and decodes every message with ``@foxglove/rosmsg2-serialization``, as
Foxglove does. Where node or npm is absent, or the packages cannot be installed (no
registry), the calling test is skipped with one line saying so.
"""

import atexit
import functools
import json
from pathlib import Path
import shutil
import subprocess
import tempfile
from typing import Dict, Optional, Tuple

import pytest

FOXGLOVE_PACKAGES = ('@mcap/core@2.2.2', '@foxglove/rosmsg@5.0.5',
                     '@foxglove/rosmsg2-serialization@3.1.0', '@foxglove/wasm-zstd@1.0.1')
INSTALL_TIMEOUT_S = 300
DECODE_TIMEOUT_S = 300

DECODE_JS = r"""
import { readFileSync } from 'node:fs';
import { McapStreamReader } from '@mcap/core';
import { parse } from '@foxglove/rosmsg';
import { MessageReader } from '@foxglove/rosmsg2-serialization';
import zstd from '@foxglove/wasm-zstd';

await zstd.isLoaded;
const reader = new McapStreamReader({
  decompressHandlers: { zstd: (data, size) => zstd.decompress(data, Number(size)) },
});
reader.append(readFileSync(process.argv[2]));
const out = { schemas: 0, channels: 0, messages: 0, decoded: 0, topics: {}, errors: [],
              first: {} };
const fail = (what, err) => {
  if (out.errors.length < 20) out.errors.push(`${what}: ${err && err.message || err}`);
};
const schemas = new Map();
const readers = new Map();
for (let record; (record = reader.nextRecord()); ) {
  if (record.type === 'Schema') {
    schemas.set(record.id, record);
    out.schemas += 1;
  } else if (record.type === 'Channel') {
    out.channels += 1;
    const schema = schemas.get(record.schemaId);
    try {
      const text = new TextDecoder().decode(schema.data);
      readers.set(record.id, { topic: record.topic,
                               reader: new MessageReader(parse(text, { ros2: true })) });
    } catch (err) {
      fail(`${record.topic} (${schema && schema.name})`, err);
    }
  } else if (record.type === 'Message') {
    out.messages += 1;
    const entry = readers.get(record.channelId);
    if (!entry) continue;
    try {
      const msg = entry.reader.readMessage(record.data);
      out.decoded += 1;
      out.topics[entry.topic] = (out.topics[entry.topic] || 0) + 1;
      if (!(entry.topic in out.first)) {
        out.first[entry.topic] = JSON.parse(JSON.stringify(msg, (k, v) =>
          typeof v === 'bigint' ? Number(v) : ArrayBuffer.isView(v) ? Array.from(v) : v));
      }
    } catch (err) {
      fail(entry.topic, err);
    }
  }
}
console.log(JSON.stringify(out));
"""


@functools.lru_cache(maxsize=1)
def _installed() -> Tuple[Optional[Path], str]:
    """Install the packages once per session; return (folder, '') or (None, the reason)."""
    try:
        return _install(), ''
    except RuntimeError as exc:
        return None, str(exc)


def _install() -> Path:
    """Install the packages; return the folder (raise RuntimeError with the reason)."""
    node, npm = shutil.which('node'), shutil.which('npm')
    if node is None or npm is None:
        raise RuntimeError('node and npm are not both on PATH')
    folder = Path(tempfile.mkdtemp(prefix='mcis-foxglove-'))
    atexit.register(shutil.rmtree, folder, True)
    try:
        done = subprocess.run(
            [npm, 'install', '--prefix', str(folder), '--no-audit', '--no-fund',
             '--loglevel=error', *FOXGLOVE_PACKAGES],
            capture_output=True, text=True, timeout=INSTALL_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        raise RuntimeError(f'npm install took over {INSTALL_TIMEOUT_S} s') from None
    if done.returncode != 0:
        last = (done.stderr.strip() or done.stdout.strip() or '?').splitlines()[-1]
        raise RuntimeError(f'npm install failed ({last})')
    (folder / 'decode.mjs').write_text(DECODE_JS)
    return folder


def foxglove_decode(mcap: Path) -> Dict:
    """
    Return what Foxglove's stack made of a recording (skip the test where it is missing).

    ``{'schemas', 'channels', 'messages', 'decoded': counts, 'topics': {topic: decoded},
    'errors': [first 20 failures], 'first': {topic: first decoded message as JSON}}``.
    """
    folder, reason = _installed()
    if folder is None:
        pytest.skip(f'Foxglove decoding stack unavailable: {reason}')
    done = subprocess.run(['node', str(folder / 'decode.mjs'), str(Path(mcap).resolve())],
                          cwd=folder, capture_output=True, text=True,
                          timeout=DECODE_TIMEOUT_S)
    assert done.returncode == 0, done.stderr[-4000:]
    return json.loads(done.stdout.strip().splitlines()[-1])
