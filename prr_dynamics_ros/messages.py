"""
Joint arrays to and from the ROS messages of the node and the offline tools.

Conventions (shared by every producer of these topics):

* Each per-joint term (``torque``, ``inertia``, ``coriolis``, ``gravity``,
  ``friction``) is a sensor_msgs/msg/JointState: the input's header (stamp
  and frame_id), ``name`` = the model's joint names (model order),
  ``position`` = q, ``velocity`` = the q̇ used, ``effort`` = the term
  (N or N·m).
* The mass matrix B(q) is a std_msgs/msg/Float64MultiArray, row-major, with
  ``layout.dim`` = [rows (size n, stride n·n), cols (size n, stride n)] and
  ``data_offset`` 0.

Input JointStates are matched by joint name, in any order; extra joints are
ignored.  The functions here read any object with the JointState fields, so
they also take rosbags' deserialised messages.
"""

from __future__ import annotations

import array
from typing import Any, Sequence

import numpy as np
from numpy.typing import ArrayLike
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, Header, MultiArrayDimension, MultiArrayLayout


def mass_matrix_layout(n: int) -> MultiArrayLayout:
    """Layout of an n×n row-major matrix: dims ``rows`` then ``cols``."""
    return MultiArrayLayout(
        dim=[MultiArrayDimension(label='rows', size=n, stride=n * n),
             MultiArrayDimension(label='cols', size=n, stride=n)],
        data_offset=0)


def mass_matrix_message(matrix: ArrayLike) -> Float64MultiArray:
    """Float64MultiArray of a square matrix (kg, kg·m, kg·m²), row-major."""
    matrix = np.asarray(matrix, dtype=float)
    if matrix.ndim != 2 or matrix.shape[0] != matrix.shape[1]:
        raise ValueError(f'the mass matrix must be square, got shape {matrix.shape}')
    return Float64MultiArray(layout=mass_matrix_layout(matrix.shape[0]),
                             data=array.array('d', matrix.ravel().tolist()))


def mass_matrix_from_message(message: Any) -> np.ndarray:
    """Read the (n, n) matrix of a Float64MultiArray; ValueError if the layout is not ours."""
    dims = list(message.layout.dim)
    if len(dims) != 2 or [d.label for d in dims] != ['rows', 'cols']:
        raise ValueError(f'mass matrix layout must have dims rows, cols; got '
                         f'{[d.label for d in dims]}')
    rows, cols = dims
    n = rows.size
    data = np.asarray(message.data, dtype=float)
    if (cols.size != n or rows.stride != n * n or cols.stride != n
            or message.layout.data_offset != 0 or data.size != n * n):
        raise ValueError(f'inconsistent mass matrix layout: rows {rows.size}/{rows.stride}, '
                         f'cols {cols.size}/{cols.stride}, offset {message.layout.data_offset}, '
                         f'{data.size} values')
    return data.reshape(n, n).copy()


def term_message(header: Header, joint_names: Sequence[str], q: ArrayLike, qd: ArrayLike,
                 effort: ArrayLike) -> JointState:
    """Build the JointState of one per-joint term: ``effort`` = the term, q and q̇ beside it."""
    return JointState(header=header, name=list(joint_names),
                      position=array.array('d', np.asarray(q, dtype=float).tolist()),
                      velocity=array.array('d', np.asarray(qd, dtype=float).tolist()),
                      effort=array.array('d', np.asarray(effort, dtype=float).tolist()))


def joint_arrays(message: Any, joint_names: Sequence[str]
                 ) -> tuple[np.ndarray, np.ndarray | None]:
    """
    Positions and velocities of ``joint_names``, in that order, from a JointState.

    Returns (q, q̇), q̇ ``None`` when the message has no velocities.  Raises
    ValueError naming the problem: a missing or duplicate joint, mismatched
    array lengths, NaN or inf.  The message is not modified.
    """
    names = list(message.name)
    position, velocity = message.position, message.velocity
    if len(position) != len(names) or len(velocity) not in (0, len(names)):
        raise ValueError(f'mismatched array lengths: {len(names)} names, {len(position)} '
                         f'positions, {len(velocity)} velocities')
    if len(set(names)) != len(names):
        raise ValueError(f'duplicate joint name in {names}')
    missing = [name for name in joint_names if name not in names]
    if missing:
        raise ValueError(f'missing joint {missing[0]!r} (message has {names})')
    index = [names.index(name) for name in joint_names]
    q = np.array([position[i] for i in index], dtype=float)
    qd = np.array([velocity[i] for i in index], dtype=float) if len(velocity) else None
    if not np.all(np.isfinite(q)) or (qd is not None and not np.all(np.isfinite(qd))):
        raise ValueError('NaN or inf value')
    return q, qd


class OutputMessages:
    """
    The node's output messages for one model, built once and refilled per sample.

    Refilling (:meth:`fill`) sets only what changes; publishing serialises a
    message at once, so reusing the objects is safe.
    """

    def __init__(self, joint_names: Sequence[str], terms: Sequence[str]) -> None:
        n = len(joint_names)
        self.terms = tuple(terms)
        self.joint_states = {}
        for term in self.terms:
            message = JointState()
            message.name = list(joint_names)
            self.joint_states[term] = message
        self.mass_matrix = Float64MultiArray(layout=mass_matrix_layout(n))

    def fill(self, header: Header, q: Sequence[float], qd: Sequence[float],
             terms: dict[str, Sequence[float]], mass_matrix: Sequence[float]) -> None:
        """Set header, q, q̇ and each term's effort; ``mass_matrix`` row-major, n·n floats."""
        position = array.array('d', q)
        velocity = array.array('d', qd)
        for term, message in self.joint_states.items():
            message.header = header
            message.position = position
            message.velocity = velocity
            message.effort = array.array('d', terms[term])
        self.mass_matrix.data = array.array('d', mass_matrix)
