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

"""The latency budgets: how long before a plan's start its solve begins.

By default they track what solves take now: 1.5 x the 90th percentile of the last 20 full
solves, or 1.2 x the 90th percentile of the last 20 updates, plus ``latency_margin_s``,
clamped to ``[min_latency_budget_s, max_latency_budget_s]``. A refusal for reach removes
the slowest sample, so a run of refusals walks the budget back instead of freezing it (the
latch-up of a budget that only grows); ``latency_budget_s`` > 0 fixes it instead. Head
starts have a latency of their own (:meth:`LatencyBudget.head_start_latency_s`).
"""

from __future__ import annotations

from collections import deque

from dcnlp_planner.supervisor.data import SupervisorSettings

#: The least time (s) from a new ball's estimate to its head start's first command when
#: ``head_start_latency_s`` tracks what head starts take (its default, 0).
MIN_HEAD_START_LATENCY_S = 0.02


class LatencyBudget:
    """The last 20 durations (s) of full solves, updates and head starts, and their budgets."""

    def __init__(self, settings: SupervisorSettings, lock) -> None:
        self.settings = settings
        self._lock = lock
        self._times = {"full": deque(maxlen=20), "update": deque(maxlen=20),
                       "head_start": deque(maxlen=20)}

    def samples(self, kind: str) -> list[float]:
        """Return the last ``kind`` solves' durations (s): "full", "update" or "head_start"."""
        with self._lock:
            return list(self._times[kind])

    def record(self, kind: str, seconds: float) -> None:
        """Add a sample to the latency estimate of ``kind`` (e.g. a warm-up solve)."""
        with self._lock:
            self._times[kind].append(float(seconds))

    def forget_slowest_full_locked(self) -> None:
        """Drop the slowest full solve's sample (a refusal; called with the lock held).

        Nothing is learned from a refusal, so a run of refusals walks the budget back
        toward typical solves instead of freezing it at a slow one's.
        """
        samples = self._times["full"]
        if len(samples) > 1:
            samples.remove(max(samples))

    def budget_s(self, kind: str) -> float:
        """Time (s) from the start of a ``kind`` solve ("full" or "update") to its plan's start."""
        cfg = self.settings
        if cfg.latency_budget_s > 0:
            return cfg.latency_budget_s
        with self._lock:
            samples = list(self._times[kind]) or list(self._times["full"])
        # A full solve that misses its start costs a second full solve: its budget covers
        # the slow tail (1.5 x p90). An update that misses costs its own time and a re-plan:
        # 1.2 x p90. (1.2 x p50 had a third of the updates miss on a busy machine, measured
        # in-process on a clock 4 x faster than this one: 28 updates sent and 44 re-planned
        # over 9 balls, against 97 and 24; the ball's path is predicted to the splice
        # either way.)
        quantile, factor = (90, 1.5) if kind == "full" else (90, 1.2)
        expected = factor * percentile(samples, quantile) if samples else 0.5
        return min(max(expected + cfg.latency_margin_s, cfg.min_latency_budget_s),
                   cfg.max_latency_budget_s)

    def head_start_latency_s(self) -> float:
        """``head_start_latency_s`` when set, else what head starts take on this machine.

        A head start whose checks end after its start is dropped, so the fixed 10 ms of
        before, on a machine that needed 15, dropped every one (measured on one 3x slower:
        each run's first balls waited for their full solves). 1.5 x the 90th percentile of
        the head starts timed (the warm-up's among them), as the full solve's budget, and
        never less than MIN_HEAD_START_LATENCY_S.
        """
        if self.settings.head_start_latency_s > 0:
            return self.settings.head_start_latency_s
        with self._lock:
            samples = list(self._times["head_start"])
        need = 1.5 * percentile(samples, 90) if samples else 0.0
        return max(MIN_HEAD_START_LATENCY_S, need)


def percentile(samples, q: float) -> float:
    """Return the q-th percentile of ``samples`` as numpy's (linear), in plain Python.

    Every update asks for its budget: numpy's took 0.2-0.3 ms of it for a few dozen samples.
    """
    ordered = sorted(samples)
    pos = (len(ordered) - 1) * q / 100.0
    lo = int(pos)
    hi = min(lo + 1, len(ordered) - 1)
    return float(ordered[lo] + (ordered[hi] - ordered[lo]) * (pos - lo))
