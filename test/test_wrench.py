"""
Known wrenches: link names to bodies (fixed links included) and −Jᵀw against Pinocchio's fext.

Pinocchio's ``rnea(model, data, q, v, a, fext)`` subtracts the joint effort
of the external forces ``fext`` (each in its joint's frame); the package's
τ = τ_rnea + wrench_effort must equal it, for a wrench on a URDF link that
fixed joints merge into a chain body (UR5's ``tool0``) and on a chain link.
"""

from __future__ import annotations

import numpy as np
import pytest

from prr_dynamics_ros.core.robot import urdf
from prr_dynamics_ros.core.dynamics.wrench import body_wrench, link_frames, wrench_effort
from urdf_oracle import configuration, pinocchio_model, UR5


@pytest.mark.parametrize('frame', ['tool0', 'wrist_3_link', 'forearm_link', ''])
def test_wrench_effort_against_pinocchio_fext(frame):
    import pinocchio as pin

    loaded = urdf.urdf_chain(str(UR5))
    chain = loaded.chain
    frames = link_frames(loaded, chain)
    oracle = pinocchio_model(UR5, [0, 0, -9.81])
    data = oracle.createData()
    rng = np.random.default_rng(7)
    force, moment = rng.normal(size=3) * 20, rng.normal(size=3) * 3
    body, f, mu = body_wrench(frames[frame], force, moment)
    name = frame or loaded.tip_link
    pin_frame = oracle.frames[oracle.getFrameId(name)]
    for _ in range(20):
        q, qd, qdd = (rng.uniform(-3, 3, chain.dof) for _ in range(3))
        qp = configuration(oracle, q)
        fext = [pin.Force.Zero() for _ in range(oracle.njoints)]
        fext[pin_frame.parentJoint] = pin_frame.placement.act(pin.Force(force, moment))
        expected = (pin.rnea(oracle, data, qp, qd, qdd, fext)
                    - pin.rnea(oracle, data, qp, qd, qdd))
        np.testing.assert_allclose(wrench_effort(chain, q, body, f, mu), expected,
                                   rtol=0, atol=1e-9)


def test_prr_link_names_and_base():
    from prr_dynamics_ros.params.robot import load_robot

    chain = load_robot().chain
    frames = link_frames(None, chain)
    assert set(frames) == {'', 'link0', 'link1', 'link2', 'link3'}
    assert frames[''][0] == frames['link3'][0] == 3
    q = np.array([0.1, 0.2, 0.3])
    assert not wrench_effort(chain, q, 0, [1.0, 2.0, 3.0], [0.0, 0.0, 1.0]).any()
