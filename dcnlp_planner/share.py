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

"""Installed ROS package files: the ament index lookup, and ``package://`` file names.

The standard library only (and the package's errors), so that the bag tools, the node and
the command line can use it without a ROS installation: the ROS wheels from PyPI put their
ament prefix at the virtual environment's root, and a colcon workspace puts it in
``AMENT_PREFIX_PATH``.
"""

from __future__ import annotations

import os
from pathlib import Path
import sys

from dcnlp_planner.errors import ConfigurationError

#: The scheme of a file inside an installed package's share directory, as in URDF meshes.
PACKAGE_SCHEME = "package://"


def ament_prefixes() -> list[Path]:
    """Install prefixes to search for ROS packages, in ``AMENT_PREFIX_PATH`` order.

    With ``AMENT_PREFIX_PATH`` unset or empty (a console script run from a virtual
    environment with no ROS set-up sourced), the interpreter's own prefix is used when it
    holds an ament resource index: that is where the ROS wheels from PyPI install theirs.
    """
    listed = [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    if listed:
        return listed
    own = Path(sys.prefix)
    return [own] if (own / "share" / "ament_index").is_dir() else []


def find_share_dir(package: str) -> Path | None:
    """Return ``<prefix>/share/<package>`` of the first prefix whose index names it, or None.

    The lookup ``ament_index_python`` does, without its exception when nothing is set up:
    each caller says in its own error what to install.
    """
    for prefix in ament_prefixes():
        if (prefix / "share" / "ament_index" / "resource_index" / "packages" / package).is_file():
            return prefix / "share" / package
    return None


def searched() -> str:
    """Where :func:`find_share_dir` looks, for error messages."""
    return ", ".join(str(p) for p in ament_prefixes()) or (
        "nowhere (AMENT_PREFIX_PATH is not set)")


def resolve(name: str | os.PathLike) -> Path:
    """Turn ``package://<pkg>/<relative path>`` into a path in that package's share directory.

    Any other name is returned as a path, unchanged. Raises :class:`ConfigurationError`,
    with where it looked, when the package is not installed in any ament prefix.
    """
    text = os.fspath(name)
    if not text.startswith(PACKAGE_SCHEME):
        return Path(text)
    package, _, rest = text[len(PACKAGE_SCHEME):].partition("/")
    if not package or not rest:
        raise ConfigurationError(f"{text}: a package file name is package://<package>/<path>")
    share = find_share_dir(package)
    if share is None:
        raise ConfigurationError(f"{text}: package {package!r} is not in the ament index "
                                 f"of {searched()}")
    return share / rest
