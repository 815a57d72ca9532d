"""
``~/estimate_payload`` (std_srvs/srv/Trigger): the payload on the tip link, from the efforts.

With efforts used (``effort_kind`` ``total`` or ``gravity_compensated``),
the node keeps the stamp, q, the estimator's q̇ and the efforts of every
sample that carries them in a ring of the last ``payload_window`` s
(:class:`..core.live.RecentSamples`, numpy rows, bounded).  A request fits
the payload to those samples with the running model and its payload
(:func:`..core.identification.payload.identify_payload`: the window-averaged
equations, no q̈; the whole payload, replacing the current one) and, on
success, sets ``payload.mass``, ``payload.com`` and ``payload.inertia``
through the node's own ``set_parameters_atomically``: the validation
callback of ``ros2 param set``, then the swap of the model between two
samples, as any runtime change.  The response says what was fitted (and
what the motion did not determine); it refuses (success false) with the
reason when efforts are ignored, when no samples with efforts came, when
the motion does not determine the mass and centre of mass, or while the
identification kernels of the robot are being compiled (in a thread, at the
first request, when they are not in the cache).

The fit runs in the service callback, in the executor's thread, which holds
the samples meanwhile (they queue in the subscription's history): 15-40 ms
for 10 s at 1 kHz of a 6- or 7-joint arm on a busy 2-core machine
(benchmarks/bench_payload_identification.py; the model is evaluated on a
5 ms grid, the fit is 10×10).
Neither executor answers a service later: rclpy's EventsExecutor passes a
coroutine callback's coroutine to ``send_response`` (a TypeError), and
SingleThreadedExecutor runs a pending coroutine again and again without
waiting, so that no other callback runs until it completes.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np
from rclpy.parameter import Parameter
from std_srvs.srv import Trigger

from ..core.codegen.compiled import compiler_command
from ..core.dynamics.kernels import structure_identity, structure_kernels
from ..core.errors import IdentificationError
from ..core.identification.payload import identify_payload
from ..core.live import LiveSample, RecentSamples
from ..core.model import RobotModel

#: The service (private: under the node's name).
SERVICE = '~/estimate_payload'


class PayloadService:
    """The node's ``~/estimate_payload`` service and the ring of samples it fits."""

    def __init__(self, node: Any, window: float) -> None:
        self.node = node
        stage = node.pipeline.external
        #: The samples with efforts (``None``: efforts are ignored).
        self.samples = None if stage is None else RecentSamples(node.model.dof, window)
        self._kernels: dict[bytes, str] = {}
        self.service = node.create_service(Trigger, SERVICE, self._on_request)

    def record(self, stamp_ns: int, sample: LiveSample) -> None:
        """Keep one sample that carried efforts (called by the node for each)."""
        self.samples.append(stamp_ns, sample.q, sample.qd, sample.effort)

    def resize(self, window: float) -> None:
        """Keep ``window`` s of samples from now on (``payload_window`` changed)."""
        if self.samples is not None:
            self.samples.resize(window)

    def _kernel_state(self, model: RobotModel) -> str:
        """
        Return ``ready``, ``compiling`` or ``failed`` for the regressor of ``model``'s structure.

        At the first request for a structure: its identification kernels are
        loaded when in the cache (ms); else their compilation (about 15 s)
        starts in a thread, of a kernel set of its own, so that the executor
        thread, which uses the dynamics kernels, never waits for it.  Nothing
        is compiled for a node that is never asked.  No compiler: the numpy
        kernels, ready.
        """
        key = structure_identity(model.chain)
        state = self._kernels.get(key)
        if state is not None:
            return state
        try:
            cached = isinstance(compiler_command(), str) or structure_kernels(
                model.chain, compiled=True, build=False).library('identification') is not None
        except RuntimeError:    # an untrusted cache: the compilation says so, and fails
            cached = False
        if cached:
            model.kernels.library('identification')     # from the cache, or the numpy kernels
            self._kernels[key] = 'ready'
            return 'ready'
        self._kernels[key] = 'compiling'

        def compile_kernels() -> None:
            try:
                built = structure_kernels(model.chain, compiled=True).library(
                    'identification') is not None
            except Exception:   # noqa: BLE001 - any failure: the numpy kernels
                built = False
            self._kernels[key] = 'ready' if built else 'failed'

        threading.Thread(target=compile_kernels, name='prr_dynamics_payload_kernels',
                         daemon=True).start()
        return 'compiling'

    def _on_request(self, request: Trigger.Request, response: Trigger.Response
                    ) -> Trigger.Response:
        """Fit the payload of the recent samples and set it; say what happened."""
        node = self.node
        try:
            response.message = self._estimate()
            response.success = True
        except IdentificationError as error:
            response.success, response.message = False, str(error)
        except Exception as error:   # noqa: BLE001 - a service callback must answer
            response.success = False
            response.message = f'the payload fit failed: {type(error).__name__}: {error}'
            node.get_logger().error(f'{SERVICE[2:]}: {response.message}')
            return response
        node.get_logger().info(f'{SERVICE[2:]}: '
                               f'{"done" if response.success else "refused"}: '
                               f'{response.message}')
        return response

    def _estimate(self) -> str:
        """Fit and set the payload; return what was set, or raise IdentificationError."""
        node = self.node
        if self.samples is None:
            raise IdentificationError('efforts are ignored (effort_kind: ignore): set '
                                      'effort_kind to total or gravity_compensated at start')
        window = self.samples.duration
        t, q, qd, effort = self.samples.latest()
        if len(t) < 2:
            raise IdentificationError(f'no samples with efforts in the last {window:g} s '
                                      f'({len(t)} held): joint_states must carry efforts')
        model, current = node.model, node.source.payload
        state = self._kernel_state(model)
        if state == 'compiling':
            raise IdentificationError('the identification kernels of this robot are still '
                                      'being compiled (or loaded): call again in a few '
                                      'seconds')
        if state == 'failed':
            model = RobotModel(model.chain, model.tip_link, compiled=False)
        started = time.perf_counter()
        measured = effort
        if node.pipeline.external.kind == 'gravity_compensated':
            measured = effort + model.inverse_dynamics(q, qd, np.zeros_like(q)).gravity
        fit = identify_payload(model, t, q, qd, measured, current)
        seconds = time.perf_counter() - started
        values = fit.parameter_values()
        result = node.set_parameters_atomically(
            [Parameter(name, value=value) for name, value in values.items()])
        if not result.successful:
            raise IdentificationError(f'the fitted payload was refused: {result.reason}')
        return (f'payload set: {fit.describe()}; fitted to the last {t[-1] - t[0]:.3g} s '
                f'in {1e3 * seconds:.0f} ms').replace('\n', '; ')
