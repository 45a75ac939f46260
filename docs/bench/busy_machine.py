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

"""The tracked catch on a machine S times slower, in-process.

``.venv/bin/python docs/bench/busy_machine.py S`` (``RUNS`` and ``BALLS`` in the environment).

The node's supervisor and planners (its default parameters, the shipped map, start_from
home) on a clock, and a wall-time source for its budgets, that both run S times faster than
this machine's: every solve then takes S times as long as seen by the supervisor. A
tracker's estimates of `dcnlp track`'s throws (2 mm and 0.02 m/s noise, 100 Hz, 10 ms
latency) are fed on that clock. Per ball it prints the first command's delay, the miss of
the last plan against the true ball, and the outcomes; then one summary line. Seeds
0..RUNS-1 (env RUNS, default 3), BALLS throws each (default 3). Not a test: a measurement.
"""

import os
import re
import sys
import time

import numpy as np

from dcnlp_planner import share
from dcnlp_planner.core.library import SolutionLibrary
from dcnlp_planner.core.problem import TargetRelease
from dcnlp_planner.core.solver import InterceptPlanner
from dcnlp_planner.ros import parameters
import dcnlp_planner.supervisor.catch as catch
from dcnlp_planner.tools.track import throws


def run(factor: float, seed: int, balls: int) -> list[str]:
    params = {name: default for name, default, _ in parameters.declarations()}
    params["start_from"] = "home"
    cfg = parameters.planner_config(params)
    planner, free = InterceptPlanner(cfg), InterceptPlanner(cfg.without_slots())
    planner.library = free.library = SolutionLibrary.load(
        share.resolve(parameters.SHIPPED_MAP), planner.nlp)
    origin = [10 ** 12, time.perf_counter(), 1.0]

    def clock() -> int:
        return origin[0] + int((time.perf_counter() - origin[1]) * origin[2] * 1e9)
    # The solves' durations as that machine would time them, the warm-up's among them.
    sup = catch.CatchSupervisor(planner, clock, parameters.supervisor_settings(params, ()),
                                free_planner=free, timer=lambda: time.perf_counter() * factor)
    sup.warm_up()
    origin[1:] = [time.perf_counter(), factor]
    origin[0] = 10 ** 12
    rng = np.random.default_rng(seed)
    seq, lines = 0, []
    for i, ball in enumerate(throws(balls, seed)):
        t0 = clock() + 50_000_000
        k, kinds, last, first = 0, {}, None, None
        while (clock() - t0) * 1e-9 <= 1.5:
            while t0 + (k + 1) * 10_000_000 <= clock() and k * 0.01 <= 2.0:
                seen = ball.advanced(k * 0.01)
                seen = TargetRelease(
                    tuple(np.add(seen.position_m, rng.normal(0, 0.002, 3))),
                    tuple(np.add(seen.velocity_m_s, rng.normal(0, 0.02, 3))))
                sup.on_estimate(catch.BallEstimate(seq, t0 + k * 10_000_000, seen,
                                                   f"b{i}", 0.002, 0.02))
                seq, k = seq + 1, k + 1
            out = sup.step()
            if out is None:
                time.sleep(0.0005)
                continue
            key = f"{out.kind}/{out.values.get('mode')}/{out.values.get('status')}"
            kinds[key] = kinds.get(key, 0) + 1
            if out.kind == "publish":
                first = first if first is not None else (out.plan.start_ns - t0) * 1e-9
                last = out.plan
        if last is None:
            lines.append(f"ball {i}: no plan {kinds}")
        else:
            catch_s = (last.start_ns - t0) * 1e-9 + last.solution.tf_s
            miss = np.linalg.norm(planner.model.end_effector(last.solution.q[-1])
                                  - np.asarray(ball.position_at(catch_s)))
            lines.append(f"ball {i}: first command {first * 1e3:.0f} ms, miss "
                         f"{miss * 1e3:.2f} mm {kinds}")
        print(lines[-1], flush=True)
        origin[0] += 3_000_000_000  # the arm brakes to rest between throws
    return lines


def main() -> None:
    factor = float(sys.argv[1]) if len(sys.argv) > 1 else 2.0
    runs, balls = int(os.environ.get("RUNS", 3)), int(os.environ.get("BALLS", 3))
    lines = [line for seed in range(runs) for line in run(factor, seed, balls)]
    misses = [float(m.group(1)) if (m := re.search(r"miss ([\d.]+) mm", line)) else np.inf
              for line in lines]
    updates = sum(int(n) for line in lines
                  for n in re.findall(r"'publish/update/\w+': (\d+)", line))
    replans = sum(int(n) for line in lines
                  for n in re.findall(r"'replan/update/\w+': (\d+)", line))
    print(f"S = {factor:g}: {sum(m <= 0.01e3 for m in misses)}/{len(misses)} within 1 cm of "
          f"the true ball, {sum(np.isinf(misses))} without a plan; {updates} updates sent, "
          f"{replans} re-planned")


if __name__ == "__main__":
    main()
