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

"""The clip pipe: whole clips across, read without ever blocking, the end seen."""

import threading
import time

from mcis_ros.core.motion.urdf import continuous_joints, unwrap_continuous
from mcis_ros.core.processes import clip_pipe, ClipReceiver, ClipSender, ClipValues
import numpy as np


def _clip(index, n, rng):
    values = {f'c{i}': rng.normal(size=(30, 69)) for i in range(n)}
    return ClipValues(index, 30 * index, 30, values, {c: c == 'c1' for c in values})


def test_clips_larger_than_the_pipe_arrive_whole_and_in_order():
    rng = np.random.default_rng(0)
    end, sender_end = clip_pipe()
    receiver, sender = ClipReceiver(end), ClipSender(sender_end)
    clips = [_clip(i, n, rng) for i, n in enumerate((128, 1, 0))]  # 2 MB, 17 KB, empty
    writer = threading.Thread(target=lambda: [sender.send(c) for c in clips])
    assert receiver.read() == []           # nothing there: returns at once
    writer.start()
    got = []
    deadline = time.monotonic() + 30.0
    while len(got) < 3 and time.monotonic() < deadline:
        got += receiver.read()             # never blocks, even with half a clip in the pipe
        time.sleep(0.001)
    writer.join()
    assert [c.index for c in got] == [0, 1, 2] and not receiver.closed
    for sent, came in zip(clips, got):
        assert (came.start, came.frames, came.virtual) == (sent.start, sent.frames, sent.virtual)
        assert sorted(came.values) == sorted(sent.values)
        for cid, values in sent.values.items():
            np.testing.assert_array_equal(came.values[cid], values)
    sender.close()
    assert receiver.read() == [] and receiver.closed   # the sender is gone
    receiver.close()


def test_a_read_stops_at_its_deadline_and_goes_on_later():
    rng = np.random.default_rng(1)
    end, sender_end = clip_pipe()
    receiver, sender = ClipReceiver(end), ClipSender(sender_end)
    sender.send(_clip(0, 4, rng))
    assert receiver.read(until_ns=time.time_ns() - 1) == []   # past its deadline: reads nothing
    assert [c.index for c in receiver.read()] == [0]
    sender.close()
    receiver.close()


def test_unwrap_continuous_removes_2pi_jumps_within_and_across_clips():
    t = np.linspace(0.0, 6.0, 30)
    cont = continuous_joints()
    assert cont.sum() == 2 * 22 and not cont[:3].any()     # first and last of every three
    clip = np.zeros((30, 69))
    clip[:, :] = t[:, None] * 5.0                            # prismatic and middle: left alone
    clip[:, cont] = np.angle(np.exp(1j * t))[:, None]       # wrapped to (-pi, pi]
    out = unwrap_continuous(clip, None)
    np.testing.assert_allclose(out[:, cont], np.repeat(t[:, None], cont.sum(), axis=1),
                               atol=1e-9)
    np.testing.assert_array_equal(out[:, ~cont], clip[:, ~cont])
    nxt = unwrap_continuous(clip, out[-1])                  # continues from the last row
    assert np.abs(nxt[0, cont] - out[-1, cont]).max() < np.pi
    np.testing.assert_allclose(nxt[:, cont] - out[:, cont], 2 * np.pi, atol=1e-9)
    np.testing.assert_array_equal(nxt[:, ~cont], clip[:, ~cont])
