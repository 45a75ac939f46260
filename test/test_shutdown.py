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


"""In-process rclpy ends cleanly, every time: the sample recorder run again and again.

``dcnlp record-samples`` once aborted at exit ("terminate called without an active
exception") because the context was shut down while the executor's thread still spun.
Each run here is a new process doing what record-samples does (planner node, driver,
recording, one release), and its exit status and stderr are checked.
"""

import json
import os
import subprocess
import sys

from dcnlp_planner.bag.replay import main as replay_main

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RUNS = 2


def test_recording_runs_exit_cleanly_every_time_and_replay_exactly(tmp_path, capsys):
    from ros_harness import fresh_domain_id
    code = ("import sys\n"
            "from dcnlp_planner.tools.samples import record\n"
            "record(sys.argv[1], sys.argv[2], (0.0,), progress=lambda m: None,\n"
            "       overrides={'segments': 30})\n")
    for run in range(RUNS):
        env = dict(os.environ, ROS_DOMAIN_ID=str(fresh_domain_id()))
        proc = subprocess.run([sys.executable, "-c", code, str(tmp_path), f"run{run}"],
                              cwd=ROOT, env=env, capture_output=True, text=True, timeout=180)
        assert proc.returncode == 0, (run, proc.returncode, proc.stderr[-2000:])
        assert "terminate called" not in proc.stderr, proc.stderr[-2000:]
        assert (tmp_path / f"run{run}" / "metadata.yaml").is_file()
    # The recording carries the solve's start, so the replay repeats it exactly.
    capsys.readouterr()
    assert replay_main([str(tmp_path / f"run{RUNS - 1}"), "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)["requests"]
    assert len(rows) == 1
    assert rows[0]["start"] == "recorded" and rows[0]["max_dq_rad"] == 0.0
