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

"""Transcriptions of the arm's ODE into NLP equality constraints, as swappable strategies.

Every scheme holds the torque constant over a segment (zero-order hold): the segment's
dynamics are ``f(x, u_k)`` from node k to node k+1, so a plan streams as one torque command
per segment and the continuous dynamics under that stream are what the plan predicts. The
Hermite-Simpson end-point slope is therefore ``f(x_{k+1}, u_k)``, not ``f(x_{k+1}, u_{k+1})``.

A scheme sees the dynamics only through ``f(x, fraction)``, the state derivative at state
``x`` placed at ``fraction`` of the segment (0 = start, 1 = end). The NLP builder decides what
``f`` is: the explicit forward dynamics (eq. 5), or, by default, a fresh acceleration variable
tied to the state by the inverse dynamics ``D a + h + c = tau`` (no matrix inverse, and each
dynamics expression appears once, which keeps the Hessian small). Interior states (the
Hermite-Simpson midpoint) are decision variables ("separated" form) for the same reason, and
obstacle constraints are imposed at them too.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Callable

from dcnlp_planner.errors import ConfigurationError

StateDerivative = Callable[[object, float], object]


class Transcription(ABC):
    """One way to turn ``x' = f(x, u)`` over a segment of length ``h`` into equalities."""

    name: str = ""
    order: int = 0
    #: Fractions of the segment at which interior states are decision variables.
    interior_fractions: tuple[float, ...] = ()

    @abstractmethod
    def segment(self, f: StateDerivative, x_k, interior: list, x_next, h) -> list:
        """Return the residuals of one segment; the last one is the state defect."""


class ExplicitEuler(Transcription):
    """The paper's eq. (7): ``x[k+1] = x[k] + f(x[k], u[k]) dt``. First order."""

    name = "euler"
    order = 1

    def segment(self, f, x_k, interior, x_next, h):
        return [x_next - (x_k + h * f(x_k, 0.0))]


class Trapezoidal(Transcription):
    """Trapezoidal rule with held torque. Second order."""

    name = "trapezoidal"
    order = 2

    def segment(self, f, x_k, interior, x_next, h):
        return [x_next - x_k - 0.5 * h * (f(x_k, 0.0) + f(x_next, 1.0))]


class HermiteSimpson(Transcription):
    """Separated Hermite-Simpson collocation with held torque. Fourth order in the state."""

    name = "hermite-simpson"
    order = 4
    interior_fractions = (0.5,)

    def segment(self, f, x_k, interior, x_next, h):
        (x_mid,) = interior
        f_k, f_next, f_mid = f(x_k, 0.0), f(x_next, 1.0), f(x_mid, 0.5)
        return [x_mid - 0.5 * (x_k + x_next) - h / 8.0 * (f_k - f_next),
                x_next - x_k - h / 6.0 * (f_k + 4.0 * f_mid + f_next)]


TRANSCRIPTIONS: dict[str, type[Transcription]] = {
    cls.name: cls for cls in (HermiteSimpson, Trapezoidal, ExplicitEuler)}


def make_transcription(name: str) -> Transcription:
    """Return the transcription called ``name`` (see :data:`TRANSCRIPTIONS`)."""
    try:
        return TRANSCRIPTIONS[name]()
    except KeyError as err:
        raise ConfigurationError(
            f"unknown scheme {name!r}; choose one of {sorted(TRANSCRIPTIONS)}") from err
