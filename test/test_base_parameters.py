"""The base parameters: what the torques determine of π, found numerically for any robot."""

import numpy as np
import pytest

from urdf_oracle import PANDA, PANDA_FINGERS, UR5
from prr_dynamics_ros import load_robot, load_urdf
from prr_dynamics_ros.core.identification.base import base_parameters
from prr_dynamics_ros.core.robot.inertial import body_names


def robots():
    return {'prr': load_robot(), 'ur5': load_urdf(UR5),
            'panda': load_urdf(PANDA, fixed_joints=PANDA_FINGERS)}


@pytest.mark.parametrize('name', ['prr', 'ur5', 'panda'])
def test_the_base_regressor_gives_the_same_torques(name):
    # For states and parameters the decomposition never saw: Y·π = Y_b·β.
    model = robots()[name]
    base = base_parameters(model)
    rng = np.random.default_rng(11)
    q, qd, qdd = (rng.normal(0, 2, (50, model.dof)) for _ in range(3))
    y = model.regressor(q, qd, qdd)
    for _ in range(5):
        pi = rng.normal(size=10 * model.dof)
        np.testing.assert_allclose(y @ pi, base.columns(y) @ base.values(pi),
                                   rtol=1e-10, atol=1e-9)
    # and the base columns are independent: the stacked base regressor has full rank
    stacked = base.columns(y).reshape(-1, base.rank)
    assert np.linalg.matrix_rank(stacked) == base.rank
    assert np.isfinite(base.condition)


def test_the_pandas_43_base_parameters():
    # Gaz, Cognetti, Oliva, Robuffo Giordano and De Luca (RA-L 2019) identified the Panda
    # with 43 base inertial parameters.
    assert base_parameters(robots()['panda']).rank == 43


def test_a_parameter_that_changes_no_torque_is_not_a_base_parameter():
    # The PRR's link 1 only translates along z0: its inertia never enters any torque, nor
    # do its first moments (link 1 does not turn); its mass does, with the other masses.
    model = robots()['prr']
    base = base_parameters(model)
    names = body_names(model.joint_names)
    described = ' '.join(base.describe(names))
    for silent in ('joint1.Ixx', 'joint1.Iyy', 'joint1.Izz', 'joint1.Ixy', 'joint1.mcx'):
        assert silent not in described
    assert 'joint1.m' in described
