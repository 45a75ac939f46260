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

"""The one exception tree of dcnlp_planner.

Every error the package raises on purpose derives from :class:`DcnlpError`, so a caller
(the CLI, the node) can catch one class and turn it into a message and an exit code or an
ERROR diagnostic. Messages say what was wrong and what to do about it.
"""


class DcnlpError(Exception):
    """Base class of every error raised by dcnlp_planner."""


class InvalidInputError(DcnlpError, ValueError):
    """A value given to the planner is malformed (NaN, infinite, negative radius, ...)."""


class UnreachableTargetError(InvalidInputError):
    """The ball never passes through the arm's workspace within the allowed time."""


class ObstacleConflictError(InvalidInputError):
    """An obstacle contains the start configuration or the intercept region."""


class ConfigurationError(DcnlpError, ValueError):
    """A planner configuration or parameter value is not supported."""


class SolverError(DcnlpError):
    """The NLP solver did not return a usable plan."""


class BagError(DcnlpError):
    """A recording could not be written, read or replayed."""


class MapFileError(DcnlpError):
    """A catchability map (solution library) file is missing, damaged or does not fit."""
