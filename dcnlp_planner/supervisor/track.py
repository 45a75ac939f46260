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

"""The ball's track: which ball an estimate is of, its fused state, the gate and outliers.

An estimate refines the current target when it carries the same non-empty tracker id
(``target_id``, the Odometry's ``child_frame_id``), or, without an id, when its position
lies within the gate of the current target's prediction at its stamp: ``gate_m`` plus
``gate_sigmas`` standard deviations of both estimates' position uncertainty (from
``pose.covariance``). Anything else is a new ball and a new target. The newest estimate of
a ball is planned from after fusing the ball's estimates of the last ``fusion_window_s``
(a weighted ballistic fit, :func:`fuse`).

Without ids, a ball past its catch is still seen: in the hand, off its ballistic track, so
outside any gate. Its estimates within :data:`HELD_RADIUS_M` of the end effector are taken
as that ball's, not as a new ball's (the arm went for the ball it carried).
"""

from __future__ import annotations

from dataclasses import replace
import math
from typing import Callable

import numpy as np

from dcnlp_planner.core.problem import TargetRelease
from dcnlp_planner.supervisor.data import BallEstimate, Outcome, Plan, SupervisorSettings

#: An estimate without an id this near the end effector (m), once its ball is past its
#: catch, is of the ball in the hand: the capture radius (2 cm) and the tip-to-ball offset
#: it leaves, a tracker's noise (3 sigma of 5 mm) and what the arm's tracking of its plan
#: adds, with margin. A new ball is first seen metres from the arm.
HELD_RADIUS_M = 0.1


class TargetTracker:
    """The targets, the newest fused estimate of the current one, and its outliers.

    Its methods are called with the supervisor's lock held (the ``_locked`` ones), or take
    it themselves: ``lock`` is the one lock of the supervisor's parts.
    """

    def __init__(self, settings: SupervisorSettings, lock) -> None:
        self.settings = settings
        self._lock = lock
        self.target = 0            # serial of the current target (0: none yet)
        self.newest: BallEstimate | None = None
        self.lost = 0              # a target lost or past its catch: estimates dropped
        # A lost target whose path missed the reach: its estimates are still checked, and
        # planned again once one comes within reach (early ones are the noisiest).
        self.unreachable = 0
        self._history = BallTrack(500)  # raw estimates of the ball
        self._outliers = 0  # estimates of the current ball ignored in a row
        self._outlier_since_ns: int | None = None  # the stamp of the first of them
        self.counts = {"estimates": 0, "targets": 0, "refined": 0, "outliers": 0,
                       "restarted": 0, "refused": 0, "in_hand": 0}

    def accept_locked(self, est: BallEstimate, now: int, in_force: Plan | None,
                      end_effector_at: Callable[[int], list[np.ndarray]] | None = None
                      ) -> tuple[Outcome | None, bool]:
        """Take ``est``; return its refusal (or None) and whether it begins a new target.

        ``in_force``: the plan in force (a ball without ids is being caught while its
        plan's catch is ahead). ``end_effector_at(stamp_ns)``: where the end effector was
        (positions in m, base frame, as far as known), so that a ball carried after its
        catch is told from a new one without ids. Called with the lock held.
        """
        cfg = self.settings
        self.counts["estimates"] += 1
        if (est.stamp_ns - now) * 1e-9 > cfg.max_future_s:
            self.counts["refused"] += 1
            return Outcome("refuse", "ERROR", "rejected", (
                f"estimate {est.sequence} rejected: stamped "
                f"{(est.stamp_ns - now) * 1e-9:.1f} s in the future (more than "
                f"{cfg.max_future_s:g} s): check the tracker's clock"),
                {"request_id": est.sequence}), False
        old = self.newest
        same = old is not None and self._same_target(old, est)
        if (not same and old is not None and not (old.target_id or est.target_id)
                and end_effector_at is not None and self._past_catch(now, in_force)):
            seen = np.asarray(est.release.position_m)
            same = any(float(np.linalg.norm(seen - tip)) <= HELD_RADIUS_M
                       for tip in end_effector_at(est.stamp_ns))
            self.counts["in_hand"] += same
        if same and est.stamp_ns < old.stamp_ns:
            self.counts["refused"] += 1
            return Outcome("refuse", "WARN", "stale", (
                f"estimate {est.sequence} ignored: stamped "
                f"{(old.stamp_ns - est.stamp_ns) * 1e-9:.3f} s before estimate "
                f"{old.sequence} of the same ball (stamps going backwards); the newer "
                "one is kept"), {"request_id": est.sequence}), False
        outlier, restart = self._outlier(old, est, same, now, in_force)
        if outlier is not None:
            return outlier, False
        self._outliers, self._outlier_since_ns = 0, None
        new = not same or restart
        if not new:
            self.counts["refined"] += 1
        else:
            # A restart is outside the gate for as long as outlier_window_s: the ball
            # did move (hit, or the tracker's estimate jumped back after drifting, or
            # its first estimate was the glitch). Its track starts again from here as a
            # new target of the same id, so a refusal of the old track (a ball that
            # "never comes within reach") does not drop it.
            self.target += 1
            self.counts["restarted" if restart else "targets"] += 1
            self._history.clear()
        self._history.append(est)
        self.newest = self._history.fused(cfg.fusion_window_s, cfg.gravity_m_s2)
        return None, new

    def _past_catch(self, now_ns: int, in_force: Plan | None) -> bool:
        """Whether the current ball is past its catch: dropped, or its plan's catch is past."""
        if self.target == self.lost:
            return True
        return (in_force is not None and in_force.target == self.target
                and (in_force.mode == "stop"
                     or now_ns >= in_force.start_ns + int(in_force.solution.tf_s * 1e9)))

    def drop(self, target: int) -> None:
        """Plan no more of ``target``: lost, or past its last splice (its estimates counted)."""
        with self._lock:
            self.lost = target

    def _outlier(self, old: BallEstimate | None, est: BallEstimate, same: bool, now_ns: int,
                 in_force: Plan | None) -> tuple[Outcome | None, bool]:
        """Return ``est``'s refusal as the current ball's outlier (or None), and a restart.

        The second value says whether the ball's track restarts from ``est`` instead.

        One wild estimate of a tracker (a reflection, a mismatched blob) fused into a
        half-second fit moved it by centimetres: measured in-process, a 0.3 m glitch 0.3 s
        into the paper's drop left the plan in force 20-22 mm from the ball at the catch
        (1.4 mm without), three in a row 55-66 mm. So an estimate outside the gate is ignored
        when it carries the ball's target id, or, without ids, while the ball's plan is in
        force and its catch still ahead (without ids, three such glitches were a new ball,
        and the arm went for it, 0.3 m from the real one), for up to ``outlier_window_s``
        from the first such estimate in a row. In time, not in estimates, so that one glitch
        is ignored whatever the tracker's rate, and a jump that lasts is believed as soon.
        Called with the lock held.
        """
        cfg = self.settings
        if old is None or cfg.outlier_window_s <= 0 or self.target == self.lost:
            # A ball past its catch (or dropped) is not planned any more, wherever the
            # tracker sees it: in the hand it is not on its ballistic track.
            return None, False
        if old.target_id or est.target_id:
            if not (same and old.target_id):
                return None, False  # another id: another ball
            inside, miss_m, gate_m = self._gate(old, est)
        else:
            if same:
                return None, False
            plan = in_force
            if (plan is None or plan.target != self.target
                    or now_ns >= plan.start_ns + int(plan.solution.tf_s * 1e9)):
                return None, False  # no ball being caught: this one is a new ball
            inside, miss_m, gate_m = self._gate(old, est)
        if inside:
            return None, False
        since = self._outlier_since_ns if self._outliers else est.stamp_ns
        if (est.stamp_ns - since) * 1e-9 > cfg.outlier_window_s:
            # Without ids the caller makes it a new ball (it is not the same one).
            return None, bool(est.target_id)
        self._outliers += 1
        self._outlier_since_ns = since
        self.counts["outliers"] += 1
        self.counts["refused"] += 1
        ball = f"ball {est.target_id!r}" if est.target_id else "the ball being caught"
        return Outcome("refuse", "WARN", "outlier", (
            f"estimate {est.sequence} ignored as an outlier of {ball}: {miss_m * 1e3:.0f} mm "
            f"from its track predicted to its stamp (the gate is {gate_m * 1e3:.0f} mm: "
            f"gate_m plus gate_sigmas standard deviations); {self._outliers} in a row, "
            f"ignored for up to outlier_window_s = {cfg.outlier_window_s:g} s from the first; "
            "one outside the gate after that "
            + ("restarts the ball's track" if est.target_id else "is a new ball")),
            {"request_id": est.sequence, "target_id": est.target_id,
             "innovation_m": miss_m, "gate_m": gate_m}), False

    def _same_target(self, old: BallEstimate, new: BallEstimate) -> bool:
        if old.target_id or new.target_id:
            return old.target_id == new.target_id
        return self._gate(old, new)[0]

    def _gate(self, old: BallEstimate, new: BallEstimate) -> tuple[bool, float, float]:
        """Whether ``new`` is within the gate of ``old``'s track, its distance (m), the gate (m).

        ``old`` (the fused estimate) is carried ballistically to ``new``'s stamp; the gate is
        ``gate_m`` plus ``gate_sigmas`` standard deviations of the two positions' variances
        and of ``old``'s velocity's over the gap.
        """
        cfg = self.settings
        dt = (new.stamp_ns - old.stamp_ns) * 1e-9
        predicted = old.release.position_at(dt, cfg.gravity_m_s2)
        var = ((old.position_sigma_m or 0.0) ** 2 + (new.position_sigma_m or 0.0) ** 2
               + (dt * (old.velocity_sigma_m_s or 0.0)) ** 2)
        gate = cfg.gate_m + cfg.gate_sigmas * math.sqrt(var)
        miss = float(np.linalg.norm(np.asarray(new.release.position_m) - predicted))
        return miss <= gate, miss, gate


def fuse(history, window_s: float, gravity_m_s2: float) -> BallEstimate:
    """Return the newest estimate of ``history`` refined by a fit of the ball's flight.

    A ballistic path ``p(t) = p0 + v0 t + g t^2 / 2`` (gravity known) is fitted by weighted
    least squares to the estimates within ``window_s`` of the newest: to their positions,
    weighted by their position variance, and, when every one of them carries both
    variances, to their velocities too, weighted by their velocity variance. Position,
    velocity and their standard deviations at the newest stamp come from the fit. Fewer
    than 3 estimates, a span under 20 ms, or ``window_s`` 0 leave the newest estimate as it
    is. Trackers that already filter (their estimates are correlated) should set the
    window to 0. ``history`` is in stamp order, as :class:`BallTrack` keeps it.

    Why the velocities: a fit of positions alone knows the velocity only from the span.
    Over a ball's first 20-30 ms (2 mm noise) that is 0.1-0.15 m/s of uncertainty, 5-7 x a
    tracker's own velocity's, and a ball's first plans came from it: measured in-process,
    an early fused velocity 0.25 m/s off sent the first update 1 m wide of the ball.
    """
    track = BallTrack(max(len(history), 1))
    for est in history:
        track.append(est)
    return track.fused(window_s, gravity_m_s2)


class BallTrack:
    """One ball's raw estimates as arrays, for :func:`fuse` at every new estimate.

    The fit runs in the subscription callback of every estimate (the executor's thread,
    holding the GIL the solver's Python needs). Gathered from the estimate objects and
    solved by lstsq, it took 0.40 ms at 50 estimates; from these rows, in closed form,
    0.20 ms (measured in one process). The stamps are kept apart, as int64 ns: a float
    loses 256 ns at today's stamps.
    """

    def __init__(self, capacity: int = 500) -> None:
        self.capacity = capacity
        # Twice the capacity: the oldest half is dropped in one copy when full.
        self._stamps = np.zeros(2 * capacity, dtype=np.int64)
        self._rows = np.zeros((2 * capacity, 8))
        self._n = 0
        self._newest: BallEstimate | None = None

    def __len__(self) -> int:
        return min(self._n, self.capacity)

    def clear(self) -> None:
        self._n, self._newest = 0, None

    def append(self, est: BallEstimate) -> None:
        if self._n == 2 * self.capacity:
            keep = self.capacity
            self._stamps[:keep] = self._stamps[self._n - keep:self._n]
            self._rows[:keep] = self._rows[self._n - keep:self._n]
            self._n = keep
        k = self._n
        self._stamps[k] = est.stamp_ns
        self._rows[k, 0:3] = est.release.position_m
        self._rows[k, 3:6] = est.release.velocity_m_s
        self._rows[k, 6] = math.nan if est.position_sigma_m is None else est.position_sigma_m
        self._rows[k, 7] = est.velocity_sigma_m_s or math.nan
        self._n += 1
        self._newest = est

    def fused(self, window_s: float, gravity_m_s2: float) -> BallEstimate:
        """Return the newest estimate refined by the fit of :func:`fuse`."""
        newest = self._newest
        if newest is None:
            raise ValueError("fused() of an empty BallTrack: append an estimate first")
        if window_s <= 0:
            return newest
        lo = max(0, self._n - self.capacity)
        stamps = self._stamps[lo:self._n]
        # The window from the newest back (the stamps ascend: older ones are "stale").
        first = int(np.searchsorted(stamps, newest.stamp_ns - window_s * 1e9, side="left"))
        stamps, rows = stamps[first:], self._rows[lo + first:self._n]
        if len(stamps) < 3 or (newest.stamp_ns - int(stamps[0])) * 1e-9 < 0.02:
            return newest
        t = (stamps - newest.stamp_ns) * 1e-9
        sigma, vsigma = rows[:, 6], rows[:, 7]
        known = not np.isnan(sigma).any()
        # Weights 1/variance; without every position variance, equal weights and no sigma.
        w = 1.0 / sigma ** 2 if known else np.ones_like(t)
        # The weighted least squares of p(t) - g t^2 / 2 = p0 + v0 t, as the 2 x 2 normal
        # equations the three axes share, summed and solved in closed form: each numpy
        # call on a few dozen numbers costs what its arithmetic does a hundred times.
        wt = w * t
        wtt = wt * t
        a, b, d = float(w.sum()), float(wt.sum()), float(wtt.sum())
        p = rows[:, 0:3]
        r0, r1 = w @ p, wt @ p
        r0[2] += 0.5 * gravity_m_s2 * d
        r1[2] += 0.5 * gravity_m_s2 * float(wtt @ t)
        if known and not np.isnan(vsigma).any():
            # Each velocity is v0 + g t: a row [0, 1] per estimate, weighted by its variance.
            u = 1.0 / vsigma ** 2
            d += float(u.sum())
            r1 += u @ rows[:, 3:6]
            r1[2] += gravity_m_s2 * float(u @ t)
        det = a * d - b * b
        position, velocity = (d * r0 - b * r1) / det, (a * r1 - b * r0) / det
        pos_sigma = vel_sigma = None
        if known:
            pos_sigma, vel_sigma = math.sqrt(d / det), math.sqrt(a / det)
        return replace(newest, release=TargetRelease(tuple(position.tolist()),
                                                     tuple(velocity.tolist())),
                       position_sigma_m=pos_sigma, velocity_sigma_m_s=vel_sigma)
