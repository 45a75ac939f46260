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


"""The user's guide and its reference pages: links resolve, and nothing goes undocumented.

README.md is the guide; ``docs/*.md`` one reference page a concern. Every relative link
in them must resolve; every ``dcnlp`` subcommand, every ``planner_node`` parameter and every
``sim_cell`` parameter must be named in ``docs/``; and ``docs/benchmarks.md`` must be what
``dcnlp bench --markdown`` writes from the newest bench JSON in ``docs/bench/`` (a
generated page, never edited by hand).
"""

import json
from pathlib import Path
import re

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
LINK = re.compile(r"\]\(([^)\s]+)\)")


def _docs_text() -> str:
    return "\n".join(p.read_text() for p in sorted((ROOT / "docs").rglob("*.md")))


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_resolves(page):
    broken = []
    for target in LINK.findall(page.read_text()):
        if re.match(r"[a-z]+:", target) or target.startswith("#"):
            continue
        path = (page.parent / target.split("#", 1)[0]).resolve()
        if not path.exists():
            broken.append(target)
    assert not broken, f"{page.name}: links that resolve to nothing: {broken}"


def test_the_readme_is_a_guide_of_at_most_400_lines_that_links_every_page():
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 400
    linked = {(ROOT / t.split("#", 1)[0]).resolve() for t in LINK.findall(text)}
    pages = set((ROOT / "docs").glob("*.md"))
    assert pages <= linked, f"pages the README never links: {sorted(pages - linked)}"


def test_every_dcnlp_subcommand_is_documented():
    from dcnlp_planner.tools.cli import build_parser
    parser = build_parser()
    [sub] = [a for a in parser._actions if a.dest == "command"]
    text = _docs_text()
    missing = [name for name in sub.choices if f"dcnlp {name}" not in text]
    assert not missing, f"dcnlp subcommands docs/ never names: {missing}"


def test_every_node_and_cell_parameter_is_documented():
    from dcnlp_planner.ros.parameters import declarations
    from dcnlp_planner.ros.sim_cell import _declarations
    node, cell = (ROOT / "docs" / "node.md").read_text(), _docs_text()
    missing = [d[0] for d in declarations() if f"`{d[0]}`" not in node]
    assert not missing, f"planner_node parameters docs/node.md never names: {missing}"
    missing = [d[0] for d in _declarations() if f"`{d[0]}`" not in cell]
    assert not missing, f"sim_cell parameters docs/ never names: {missing}"


def test_the_benchmark_page_is_written_from_the_newest_bench_json():
    from dcnlp_planner.tools.bench import history_row, markdown
    runs = sorted((ROOT / "docs" / "bench").glob("bench_*.json"))
    newest = runs[-1]
    source = str(newest.relative_to(ROOT))
    expected = markdown(json.loads(newest.read_text()), source)
    assert (ROOT / "docs" / "benchmarks.md").read_text() == expected, (
        f"docs/benchmarks.md is not dcnlp bench --markdown {source}: write it again")
    rows = [json.loads(line) for line in
            (ROOT / "docs" / "bench" / "history.jsonl").read_text().splitlines()]
    assert {r["source"] for r in rows} == {p.name for p in runs}
    assert rows[-1] == history_row(json.loads(newest.read_text()), newest.name)
