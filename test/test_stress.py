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

"""Load: a burst and a short soak against a planner_node process (the long soak: stress)."""

from dcnlp_planner.tools import stress


def test_burst_and_short_soak_leave_nothing_unaccounted():
    res = stress.run(burst=300, soak_s=8.0, segments=30, progress=lambda m: None)
    burst = res["burst_result"]
    assert burst["sent"] == 300 and burst["unaccounted"] == 0
    assert burst["superseded"] >= 250  # latest wins
    for part in ("soak_valid", "soak_invalid"):
        assert res[part]["unaccounted"] == 0, res[part]
    assert res["soak_invalid"]["rejected"] + res["soak_invalid"]["superseded"] == \
        res["soak_invalid"]["sent"]
    assert res["soak_invalid"]["solved"] == 0  # a bad input never becomes a plan
    assert res["node_alive"]
    # The executor answers bad input while the worker solves.
    assert res["bad_input_diagnostic_s"]["p50"] < 0.5
    assert res["rss_end_mb"] < 1000
