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

"""Docstring check, as ament_pep257 runs it in a ROS package's test suite."""

import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# ament_pep257's default: the pep257 convention minus the "missing docstring" family and
# D404.
AMENT_IGNORE = "D100,D101,D102,D103,D104,D105,D106,D107,D404"


@pytest.mark.linter
@pytest.mark.pep257
def test_pep257():
    try:
        from ament_pep257.main import main
    except ImportError:  # a plain virtualenv: the same selection through pydocstyle
        targets = [os.path.join(ROOT, d) for d in ("dcnlp_planner", "msg_adapters", "test")]
        proc = subprocess.run([sys.executable, "-m", "pydocstyle", "--convention=pep257",
                               "--add-ignore", AMENT_IGNORE,
                               *targets], capture_output=True, text=True)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        return
    rc = main(argv=[".", "test"])
    assert rc == 0, "Found code style errors / warnings"
