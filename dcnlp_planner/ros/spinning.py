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

"""In-process rclpy with an orderly end: spin in a thread, stop it, then tear down.

Shutting a context down while another thread is still inside ``executor.spin`` can abort
the process ("terminate called without an active exception": a C++ thread destroyed while
joinable). :class:`BackgroundSpinner` therefore stops in a fixed order: the spinning
thread is told to stop and joined, then the executor is shut down, then the nodes are
destroyed, then the context. Every in-process user (samples, harness, tests) goes through it.
"""

from __future__ import annotations

import logging
import signal
import sys
import threading
from typing import Callable, Iterable

import rclpy
from rclpy.context import Context
from rclpy.exceptions import ParameterException
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

LOG = logging.getLogger(__name__)


def light_executor(context: Context | None = None) -> Executor:
    """Return the executor a node that takes sensor streams should spin in.

    rclpy's EventsExecutor (``rclpy.experimental``, in Jazzy's rclpy since 7.1) dispatches
    a message for about a third of the CPU the SingleThreadedExecutor spends: measured with
    JointState at 250 Hz, 8 % of a core against 19 %. On two cores that is time the solver
    gets. Where it is missing, the SingleThreadedExecutor does the same work.
    """
    try:
        from rclpy.experimental import EventsExecutor
    except ImportError:
        return SingleThreadedExecutor(context=context)
    return EventsExecutor(context=context)


class BackgroundSpinner:
    """Spin ``nodes`` of ``context`` in a thread until :meth:`stop`.

    >>> context = rclpy.Context(); rclpy.init(context=context)
    >>> spinner = BackgroundSpinner(context, [node])
    >>> ...
    >>> spinner.stop()   # joins, shuts the executor, destroys the nodes, shuts the context
    """

    def __init__(self, context: Context, nodes: Iterable[Node],
                 executor: Executor | None = None, period_s: float = 0.01) -> None:
        self.context = context
        self.nodes = list(nodes)
        self.executor = executor if executor is not None else SingleThreadedExecutor(
            context=context)
        for node in self.nodes:
            self.executor.add_node(node)
        self._period_s = period_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, name="dcnlp-spin", daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        # spin_once with a short timeout, not spin(): the loop must notice _stop promptly.
        while not self._stop.is_set() and self.context.ok():
            try:
                self.executor.spin_once(timeout_sec=self._period_s)
            except rclpy.executors.ExternalShutdownException:
                return

    def stop(self, *, shutdown_context: bool = True, timeout_s: float = 5.0) -> bool:
        """Stop spinning and tear down in order; return False if the thread did not end."""
        self._stop.set()
        self._thread.join(timeout=timeout_s)
        joined = not self._thread.is_alive()
        if not joined:
            LOG.warning("the spinning thread did not end within %.1f s", timeout_s)
        self.executor.shutdown(timeout_sec=timeout_s)
        for node in self.nodes:
            node.destroy_node()
        if shutdown_context:
            rclpy.try_shutdown(context=self.context)
        return joined


#: Python's thread switch interval (s) a node with timed threads of its own needs: the
#: default 5 ms is how long a thread waits for the GIL while another runs Python code.
GIL_SWITCH_S = 0.0005


def shorten_gil_switch(seconds: float = GIL_SWITCH_S) -> None:
    """Lower the process's thread switch interval to ``seconds`` (never raise it).

    A node's own threads (the planner's torque stream, the cell's physics and controller)
    are late by up to the interval whenever another thread of the process runs Python.
    Measured in-process (test_track's stream): with 5 ms the node received 50 Hz
    estimates at 10-20 Hz and made 0-7 updates; with 0.5 ms 10-15 updates every run.
    """
    sys.setswitchinterval(min(sys.getswitchinterval(), seconds))


def log_at(logger, level: str, message: str) -> None:
    """Log ``message`` at a diagnostic's level ("OK", "WARN" or "ERROR")."""
    # One call site per severity: rclpy refuses a call site whose severity changes.
    if level == "ERROR":
        logger.error(message)
    elif level == "WARN":
        logger.warning(message)
    else:
        logger.info(message)


def run_node(make_node: Callable[[], Node], program: str, args=None,
             done: Callable[[Node], bool] | None = None) -> None:
    """Run a node as a console script's main: spin until SIGINT, SIGTERM or ``done(node)``.

    Our own signal handling, not rclpy's: rclpy's would shut the context down first, and a
    node could no longer publish what it owes on the way out (the planner's hold command).
    Malformed ``--ros-args``, a :class:`DcnlpError` or a refused parameter while building
    the node is printed on one line and exits 2. The node's ``shutdown()`` runs before it
    is destroyed.
    """
    from dcnlp_planner.errors import DcnlpError
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except rclpy_implementation.RCLError as err:
        # Malformed --ros-args (e.g. "-p name:=" with no value): rcl's reason, one line.
        print(f"{program}: error: bad --ros-args: {err} (a parameter is -p name:=value; "
              "an empty string is -p \"name:=''\")")
        raise SystemExit(2) from err
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    node = None
    try:
        node = make_node()
        executor = light_executor()
        executor.add_node(node)
        while not stop.is_set() and rclpy.ok() and not (done is not None and done(node)):
            executor.spin_once(timeout_sec=0.05)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except DcnlpError as err:
        print(f"{program}: error: {err}")
        raise SystemExit(2) from err
    except ParameterException as err:
        # A start-up value out of its declared range (or of the wrong type) is a user's
        # mistake, not a crash: one line saying which, instead of rclpy's traceback.
        print(f"{program}: error: {err} (see docs/node.md, Parameters)")
        raise SystemExit(2) from err
    finally:
        if node is not None:
            node.shutdown()
            node.destroy_node()
        rclpy.try_shutdown()
