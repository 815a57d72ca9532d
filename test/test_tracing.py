"""The traced straight-line kernels compute what the recursion computes directly."""

import numpy as np

from oracles import random_states
from prr_dynamics_ros import load_robot
from prr_dynamics_ros.core.dynamics.rnea import rnea_recursion
from prr_dynamics_ros.core.codegen.tracing import Trace


def test_folding_and_shared_subexpressions():
    trace = Trace()
    x, y = trace.inputs('x', 2)
    assert x * 0.0 == 0.0 and x + 0.0 is x and x * 1.0 is x and 0.0 - x is -x
    assert (x * y) is (y * x)  # commutative operations are recorded once
    assert len(trace.lines) == 2  # neg(x) and x * y


def test_kernel_equals_the_recursion_run_directly_on_arrays():
    model = load_robot()
    q, qd, qdd = random_states(256, seed=30)
    direct = np.stack(rnea_recursion(model.chain, q.T, qd.T, qdd.T, tuple(model.chain.gravity)),
                      axis=1)
    np.testing.assert_allclose(model.inverse_dynamics(q, qd, qdd).torque, direct,
                               rtol=1e-13, atol=1e-10)
