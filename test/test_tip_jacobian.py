"""The traced tip Jacobian, of one sample and of a batch, equals the numpy geometric Jacobian."""

import numpy as np
import pytest

from urdf_oracle import PANDA, PANDA_FINGERS, UR5
from prr_dynamics_ros import load_robot
from prr_dynamics_ros.core.dynamics.kinematics import geometric_jacobian, joint_frames
from prr_dynamics_ros.params.robot import load_urdf

ROBOTS = {'prr': load_robot, 'ur5': lambda: load_urdf(UR5),
          'panda': lambda: load_urdf(PANDA, fixed_joints=PANDA_FINGERS)}


@pytest.mark.parametrize('robot', ROBOTS)
def test_one_sample_local_tip_jacobian_equals_the_batch_one(robot):
    model = ROBOTS[robot]()
    rng = np.random.default_rng(11)
    q = rng.uniform(-3, 3, (50, model.dof))
    world = geometric_jacobian(model.chain, q)
    turn = np.swapaxes(joint_frames(model.chain, q)[0][:, model.dof], -1, -2)
    numpy = np.concatenate([turn @ world[:, :3], turn @ world[:, 3:]], axis=1)
    batch = model.jacobian(q, frame='local')   # the traced kernel's batch
    assert batch.shape == (len(q), 6, model.dof)
    np.testing.assert_allclose(batch, numpy, rtol=0, atol=1e-12 * np.abs(numpy).max())
    assert model.jacobian(q[:0], frame='local').shape == (0, 6, model.dof)
    for k in range(len(q)):
        for args in ((q[k],), (q[k].tolist(),), (q[k], 'local', model.dof)):
            one = model.jacobian(*args, **({} if len(args) > 1 else {'frame': 'local'}))
            assert one.shape == (6, model.dof)
            np.testing.assert_allclose(one, batch[k], rtol=0,
                                       atol=1e-12 * np.abs(batch[k]).max())
    with pytest.raises(ValueError, match='shape'):
        model.jacobian(q[0][:-1], frame='local')
