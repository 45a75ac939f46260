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


"""Every console-script command in the README, run as written with only PATH and HOME set.

A user's shell has no AMENT_PREFIX_PATH, no activated venv and none of the Makefile's
exports. Each ``.venv/bin/...`` line of the README's ``sh`` blocks runs here under
``env -i PATH=... HOME=...`` from a directory laid out like a clone (``.venv``, ``bags``,
``config`` linked in), and must exit 0. Lines for a real Jazzy install (ros2, colcon,
rosdep) cannot run on PyPI's wheels; they are listed, and any other kind of line fails.
"""

import os
from pathlib import Path
import re
import shlex
import signal
import subprocess
import sys

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: Lines that need a Jazzy install (not on PyPI), or that are the quick start itself.
NOT_RUN_HERE = ("ros2 ", "colcon ", "rosdep ", "echo ", "source ", "make ")
#: Commands that run until stopped: wait for this line, then SIGINT, expect exit 0.
LONG_RUNNING = {"planner_node": "ready: waiting for target_release"}


def _readme_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    lines = []
    for block in re.findall(r"```sh\n(.*?)```", text, re.S):
        for raw in block.replace("\\\n", " ").splitlines():
            line = raw.split(" #", 1)[0].strip()
            if line and not line.startswith("#"):
                lines.append(line)
    return lines


COMMANDS = [c for c in _readme_commands() if c.startswith(".venv/bin/")]


def test_every_readme_command_is_run_here_or_needs_a_jazzy_install():
    others = [c for c in _readme_commands()
              if not c.startswith(".venv/bin/") and not c.startswith(NOT_RUN_HERE)]
    assert not others, f"README commands this test neither runs nor explains: {others}"
    assert len(COMMANDS) >= 8


@pytest.fixture(scope="module")
def clone(tmp_path_factory):
    """A working directory like a fresh clone's, with this venv in it."""
    where = tmp_path_factory.mktemp("clone")
    venv = Path(sys.prefix)
    assert (venv / "bin" / "dcnlp").is_file(), "install the package into this venv (make test)"
    (where / ".venv").symlink_to(venv)
    for name in ("bags", "config"):
        (where / name).symlink_to(ROOT / name)
    return where


def _clean_env() -> dict:
    env = {"PATH": os.environ["PATH"], "HOME": os.environ["HOME"]}
    # The per-test DDS isolation is the one thing this suite adds; a user's shell has
    # neither, and both only keep test traffic apart.
    from ros_harness import fresh_domain_id
    env.update(ROS_DOMAIN_ID=str(fresh_domain_id()), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    return env


@pytest.mark.parametrize("command", COMMANDS)
def test_readme_command_runs_as_written(command, clone):
    argv = shlex.split(command)
    name = os.path.basename(argv[0])
    if name in LONG_RUNNING:
        proc = subprocess.Popen(argv, cwd=clone, env=_clean_env(), stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True)
        try:
            seen = []
            for line in proc.stdout:
                seen.append(line)
                if LONG_RUNNING[name] in line:
                    break
            assert LONG_RUNNING[name] in "".join(seen), "".join(seen)[-3000:]
            proc.send_signal(signal.SIGINT)
            assert proc.wait(timeout=30) == 0
        finally:
            if proc.poll() is None:
                proc.kill()
        return
    proc = subprocess.run(argv, cwd=clone, env=_clean_env(), capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, (command, proc.stdout[-2000:], proc.stderr[-3000:])
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
