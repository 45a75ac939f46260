# Copyright 2026 The dcnlp_planner Authors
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

"""The torque streamer's thread: commands at their times, replaced from a new start."""

import threading
import time

import numpy as np

from dcnlp_planner.core.execution import CommandSchedule
from dcnlp_planner.ros.streamer import TorqueStreamer


def _schedule(times_s, value: float) -> CommandSchedule:
    times = np.asarray(times_s, dtype=float)
    torques = np.full((len(times) - 1, 3), value) + np.arange(len(times) - 1)[:, None]
    return CommandSchedule(times[:-1], torques, float(times[-1]), np.full(3, -value),
                           np.zeros(3), np.zeros(3))


class _Recorder:
    def __init__(self) -> None:
        self.sent: list[tuple[int, np.ndarray]] = []
        self.clock_calls = 0
        self.lock = threading.Lock()

    def now_ns(self) -> int:
        with self.lock:
            self.clock_calls += 1
        return time.monotonic_ns()

    def publish(self, torques) -> None:
        with self.lock:
            self.sent.append((time.monotonic_ns(), np.array(torques)))


def test_commands_go_out_at_their_times_and_the_thread_does_not_poll():
    """Each command within a few ms of its due time, never before it; few clock reads.

    The streamer sleeps until shortly before each due time instead of waking every 2 ms:
    over 150 ms and 4 sends it reads the clock under 40 times (77 when it polled).
    """
    rec = _Recorder()
    streamer = TorqueStreamer(rec.publish, rec.now_ns)
    try:
        start = time.monotonic_ns() + 30_000_000
        streamer.start(_schedule([0.0, 0.04, 0.09, 0.12], 1.0), start)
        time.sleep(0.25)
    finally:
        streamer.stop()
    due = start + np.array([0.0, 0.04, 0.09, 0.12]) * 1e9
    assert len(rec.sent) == 4
    late_ms = (np.array([t for t, _ in rec.sent]) - due) * 1e-6
    assert np.all(late_ms >= 0.0), late_ms
    assert np.all(late_ms < 15.0), late_ms  # a busy CI machine's scheduling, at worst
    assert np.allclose(rec.sent[-1][1], -1.0)  # the hold command last
    assert rec.clock_calls < 40, rec.clock_calls


def test_a_new_schedule_wakes_the_thread_and_replaces_the_rest_from_its_start():
    """Sleeping toward a command 200 ms away, a schedule from 40 ms on goes out on time."""
    rec = _Recorder()
    streamer = TorqueStreamer(rec.publish, rec.now_ns)
    try:
        t0 = time.monotonic_ns()
        streamer.start(_schedule([0.2, 0.25, 0.3], 1.0), t0 + 200_000_000)
        time.sleep(0.01)
        streamer.start(_schedule([0.0, 0.03, 0.06], 5.0), t0 + 40_000_000)
        time.sleep(0.3)
    finally:
        streamer.stop()
    values = [float(v[0]) for _, v in rec.sent]
    assert values == [5.0, 6.0, -5.0], values  # nothing of the first schedule
    late_ms = (rec.sent[0][0] - (t0 + 40_000_000)) * 1e-6
    assert 0.0 <= late_ms < 15.0, late_ms
