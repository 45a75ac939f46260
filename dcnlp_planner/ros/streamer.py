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


"""Timed effort commands from a thread of their own, as a JointGroupEffortController wants."""

from __future__ import annotations

import threading
from typing import Callable

import numpy as np

from dcnlp_planner.core.execution import TorqueStream


#: How long (s) before a command's due time the streamer wakes to sleep the rest exactly.
WAKE_AHEAD_S = 0.002
#: The longest (s) it sleeps at once while a command is pending.
MAX_SLEEP_S = 0.02


class TorqueStreamer:
    """Send timed effort commands from a thread of its own.

    A new schedule replaces the old one from its start time on, and every stream ends with
    the schedule's hold command.
    """

    def __init__(self, publish: Callable[[np.ndarray], None],
                 now_ns: Callable[[], int]) -> None:
        self._publish = publish
        self._now_ns = now_ns
        self._events: list[tuple[int, np.ndarray]] = []
        self._hold: np.ndarray | None = None
        self._cv = threading.Condition()
        self._stopped = False
        self._thread = threading.Thread(target=self._run, name="dcnlp-effort", daemon=True)
        self._thread.start()

    @property
    def idle(self) -> bool:
        """Whether every command of the streams given has gone out."""
        with self._cv:
            return not self._events

    def start(self, schedule, start_ns: int) -> None:
        # The supervisor's state predictor models this very stream: one definition of it.
        stream = TorqueStream.of(schedule, start_ns)
        events = list(zip(stream.times_ns.tolist(), stream.torques))
        with self._cv:
            self._events = [e for e in self._events if e[0] < start_ns] + events
            self._hold = schedule.hold
            self._cv.notify()

    def _run(self) -> None:
        while True:
            with self._cv:
                while not self._stopped and not self._events:
                    self._cv.wait()
                if self._stopped:
                    return
                due, torques = self._events[0]
                wait_s = (due - self._now_ns()) * 1e-9
                if wait_s > 0:
                    # A new schedule wakes this wait (start notifies). Far from the due time
                    # it wakes once WAKE_AHEAD_S before it (at most every MAX_SLEEP_S, for a
                    # clock that is not the wall's, such as sim time), then sleeps the rest:
                    # waking every 2 ms, as it did, took the GIL from the solver 500 times
                    # a second during a flight.
                    self._cv.wait(wait_s if wait_s <= 2 * WAKE_AHEAD_S
                                  else min(wait_s - WAKE_AHEAD_S, MAX_SLEEP_S))
                    continue
                self._events.pop(0)
            self._publish(torques)

    def cancel(self) -> None:
        """Drop every command not yet sent (the clearance guard's braking takes over)."""
        with self._cv:
            self._events = []
            self._cv.notify()

    def stop(self, send_hold: bool = False) -> None:
        with self._cv:
            pending_hold = self._hold if (send_hold and self._events) else None
            self._events = []
            self._stopped = True
            self._cv.notify()
        self._thread.join(timeout=2.0)
        if pending_hold is not None:
            self._publish(pending_hold)
