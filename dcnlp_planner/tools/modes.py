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

"""Case 0 both ways, side by side: ``python -m dcnlp_planner.tools.modes DIR [DIR ...]``.

Each DIR holds the ``solution.json`` of a ``dcnlp solve --out DIR`` (``make demo`` writes
``results/case0`` soft and ``results/case0_intercept``). Printed: each plan's mode, status,
J (approach + stop), t_f, the end effector's speed relative to the ball at the catch
(as the open-loop check executes the plan), and the fastest joint at the catch.
"""

from __future__ import annotations

import json
import math
import os
import sys

from dcnlp_planner.errors import ConfigurationError

COLUMNS = ("mode", "status", "J", "J approach", "J stop", "t_f (s)",
           "relative speed at the catch (m/s)", "fastest joint at the catch (rad/s)")


def _number(value, fmt: str) -> str:
    return "-" if value is None or not math.isfinite(value) else format(value, fmt)


def row(doc: dict) -> tuple[str, ...]:
    """One plan's cells of the table, from its ``solution.json``."""
    rates = [abs(v) for v in doc["qd"][-1]]
    return (doc.get("catch_mode", "intercept"), doc["status"], _number(doc["cost"], ".2f"),
            _number(doc.get("cost_approach", doc["cost"]), ".2f"),
            _number(doc.get("cost_stop") or 0.0, ".2f"), _number(doc["tf"], ".4f"),
            _number(doc.get("executed_relative_speed_m_s"), ".3g"),
            _number(max(rates), ".2f"))


def table(docs: list[dict]) -> str:
    """Return the plans side by side, as a Markdown table."""
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(row(d)) + " |" for d in docs]
    return "\n".join(lines)


def load(directory: str) -> dict:
    path = os.path.join(directory, "solution.json")
    try:
        with open(path) as f:
            return json.load(f)
    except (OSError, ValueError) as exc:
        raise ConfigurationError(f"{path}: not a readable solution.json ({exc}); write it "
                                 "with dcnlp solve --out DIR") from exc


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv:
        print("usage: python -m dcnlp_planner.tools.modes DIR [DIR ...] (each with a "
              "solution.json of dcnlp solve --out DIR)", file=sys.stderr)
        return 2
    try:
        docs = [load(d) for d in argv]
    except ConfigurationError as err:
        print(f"modes: error: {err}", file=sys.stderr)
        return 2
    print(table(docs))
    return 0


if __name__ == "__main__":
    sys.exit(main())
