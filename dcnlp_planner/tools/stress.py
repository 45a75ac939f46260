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

"""Load and soak against a ``planner_node`` process: ``dcnlp stress [--burst N] [--soak S]``.

Burst: N valid releases as fast as the publisher sends them. Soak: for S seconds, random
valid and invalid releases and obstacle updates. Reported: requests answered, planned,
superseded, rejected and failed (and any unaccounted for), plan latency percentiles, how fast
a bad input gets its ERROR diagnostic while the node is busy (responsiveness), and the
node's RSS at start and end with its trend.
"""

from __future__ import annotations

import json
import math
import sys
import time

import numpy as np
from visualization_msgs.msg import Marker, MarkerArray

from dcnlp_planner.tools.harness import NodeProcess, percentiles

BAD_RELEASES = (
    ("NaN position", {"position": (math.nan, 0.5, 6.0)}),
    ("wrong frame", {"position": (1.0, 0.5, 6.0), "frame": "world"}),
    ("out of reach", {"position": (9.0, 9.0, 0.0)}),
    ("already fallen", {"position": (1.0, 0.5, -8.0)}),
    ("absurd velocity", {"position": (1.0, 0.5, 6.0), "velocity": (0.0, 900.0, 0.0)}),
    ("far future stamp", {"position": (1.0, 0.5, 6.0), "future_s": 3600.0}),
)


def _markers(rng, valid: bool) -> MarkerArray:
    m = Marker()
    m.header.frame_id = "base_link"
    m.ns, m.id, m.action = "stress", int(rng.integers(0, 3)), Marker.ADD
    m.type = Marker.SPHERE if valid else Marker.CUBE
    m.pose.position.x, m.pose.position.y, m.pose.position.z = -3.0, -3.0, 3.0 + m.id
    m.pose.orientation.w = 1.0
    m.scale.x = m.scale.y = m.scale.z = 0.4
    return MarkerArray(markers=[m])


def _count(statuses: dict, ids) -> dict:
    words = [statuses[i][1] for i in ids if i in statuses]
    out = {"sent": len(ids), "answered": len(words),
           "unaccounted": len(ids) - len(words)}
    for w in ("solved", "iterated", "superseded", "rejected", "failed", "deadline_missed",
              "inaccurate"):
        out[w] = words.count(w)
    return out


def run(burst: int = 1000, soak_s: float = 600.0, segments: int = 100, seed: int = 0,
        progress=print) -> dict:
    rng = np.random.default_rng(seed)
    out: dict = {"date": time.strftime("%Y-%m-%d"), "burst": burst, "soak_s": soak_s,
                 "segments": segments}
    with NodeProcess(["-p", f"segments:={segments}"]) as node:
        out["rss_start_mb"] = node.rss_mb()
        next_id = 0
        progress(f"burst: {burst} releases ...")
        began = time.monotonic()
        for _ in range(burst):
            node.release((1.0, 0.5 + rng.uniform(-0.05, 0.05), 6.0))
        ids = range(next_id, next_id + burst)
        next_id += burst
        node.wait(lambda: all(i in node.final_statuses() for i in ids), 120.0)
        out["burst_result"] = _count(node.final_statuses(), ids)
        out["burst_s"] = time.monotonic() - began

        progress(f"soak: {soak_s:.0f} s of random traffic ...")
        valid_sent, bad_sent = {}, {}
        rss_samples = [(0.0, node.rss_mb())]
        t0 = last_rss = time.monotonic()
        while time.monotonic() - t0 < soak_s:
            roll = rng.random()
            if roll < 0.5:
                valid_sent[next_id] = node.release(
                    (1.0 + rng.uniform(-0.1, 0.1), 0.5 + rng.uniform(-0.1, 0.1),
                     rng.uniform(6.0, 12.0)))
                next_id += 1
            elif roll < 0.8:
                _, kind = BAD_RELEASES[int(rng.integers(len(BAD_RELEASES)))]
                stamp = None
                if "future_s" in kind:
                    stamp = node.node.get_clock().now().nanoseconds + int(kind["future_s"] * 1e9)
                bad_sent[next_id] = node.release(kind["position"], kind.get("velocity",
                                                 (0.0, 0.0, 0.0)), kind.get("frame",
                                                 "base_link"), stamp)
                next_id += 1
            else:
                node.obstacles.publish(_markers(rng, valid=rng.random() < 0.7))
            time.sleep(float(rng.uniform(0.05, 1.0)))
            if time.monotonic() - last_rss > 5.0:
                last_rss = time.monotonic()
                rss_samples.append((last_rss - t0, node.rss_mb()))
        all_ids = list(valid_sent) + list(bad_sent)
        node.wait(lambda: all(i in node.final_statuses() for i in all_ids), 30.0)
        statuses = node.final_statuses()
        out["soak_valid"] = _count(statuses, list(valid_sent))
        out["soak_invalid"] = _count(statuses, list(bad_sent))
        out["plan_latency_s"] = percentiles([statuses[i][0] - t for i, t in valid_sent.items()
                                             if i in statuses and statuses[i][1] == "solved"])
        out["bad_input_diagnostic_s"] = percentiles(
            [statuses[i][0] - t for i, t in bad_sent.items() if i in statuses])
        out["rss_end_mb"] = node.rss_mb()
        out["rss_samples"] = rss_samples
        if len(rss_samples) >= 4:
            half = rss_samples[len(rss_samples) // 2:]
            t, r = np.array(half).T
            out["rss_trend_mb_per_min"] = float(np.polyfit(t, r, 1)[0] * 60.0)
        out["node_alive"] = node.proc.poll() is None
    return out


def main(args) -> int:
    res = run(args.burst, args.soak, progress=lambda m: print(m, file=sys.stderr, flush=True))
    if args.json:
        print(json.dumps(res))
        return 0
    b, v, bad = res["burst_result"], res["soak_valid"], res["soak_invalid"]
    print(f"burst of {b['sent']}: answered {b['answered']}, planned {b['solved']}, superseded "
          f"{b['superseded']}, rejected {b['rejected']}, failed {b['failed']}, unaccounted "
          f"{b['unaccounted']} ({res['burst_s']:.1f} s)")
    print(f"soak {res['soak_s']:.0f} s: valid {v['sent']} (planned {v['solved']}, superseded "
          f"{v['superseded']}, failed {v['failed'] + v['deadline_missed'] + v['inaccurate']}, "
          f"unaccounted "
          f"{v['unaccounted']}); invalid {bad['sent']} (rejected {bad['rejected']}, "
          f"unaccounted {bad['unaccounted']})")
    lat, resp = res["plan_latency_s"], res["bad_input_diagnostic_s"]
    if lat["p50"] is not None:
        print(f"plan latency p50 {lat['p50'] * 1e3:.0f} ms, p99 {lat['p99'] * 1e3:.0f} ms")
    if resp["p50"] is not None:
        print(f"bad input -> ERROR diagnostic p50 {resp['p50'] * 1e3:.0f} ms, "
              f"p99 {resp['p99'] * 1e3:.0f} ms")
    print(f"RSS {res['rss_start_mb']:.0f} MB -> {res['rss_end_mb']:.0f} MB"
          + (f", trend {res['rss_trend_mb_per_min']:+.2f} MB/min"
             if "rss_trend_mb_per_min" in res else "")
          + f"; node alive: {res['node_alive']}")
    return 0
