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

"""License header check, as ament_copyright runs it in a ROS package's test suite."""

import os
import re

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
HEADER = re.compile(r"\A# Copyright (\d{4}) The dcnlp_planner Authors\n#\n"
                    r"# Licensed under the Apache License, Version 2\.0")


def _python_files():
    for top in ("dcnlp_planner", "msg_adapters", "test", "launch"):
        for base, _, files in os.walk(os.path.join(ROOT, top)):
            yield from (os.path.join(base, f) for f in files if f.endswith(".py"))
    yield os.path.join(ROOT, "setup.py")
    yield os.path.join(ROOT, "conftest.py")


@pytest.mark.copyright
@pytest.mark.linter
def test_copyright():
    try:
        from ament_copyright.main import main
    except ImportError:  # a plain virtualenv: check the Apache-2.0 header ourselves
        missing = [p for p in _python_files() if not HEADER.match(open(p).read())]
        assert not missing, "files without the Apache-2.0 header: " + ", ".join(missing)
        return
    rc = main(argv=[".", "test"])
    assert rc == 0, "Found errors"
