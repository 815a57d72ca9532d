"""
The live node's per-message codecs: serialised JointState in, serialised outputs out.

Conventions (shared by every producer of these topics):

* Each per-joint term (``torque``, ``inertia``, ``coriolis``, ``gravity``,
  ``friction``) is a sensor_msgs/msg/JointState: the input's header (stamp
  and frame_id), ``name`` = the model's joint names (model order),
  ``position`` = q, ``velocity`` = the q̇ used, ``effort`` = the term
  (N or N·m).
* The mass matrix B(q) is a std_msgs/msg/Float64MultiArray, row-major, with
  ``layout.dim`` = [rows (size n, stride n·n), cols (size n, stride n)] and
  ``data_offset`` 0.
* With measured effort, ``external_torque`` is a JointState as the terms,
  ``effort`` = τ_ext; ``external_wrench`` a geometry_msgs/msg/WrenchStamped
  with the input's stamp and ``frame_id`` = the tip link.

Both codecs derive from the layouts of :mod:`.codecs` and work on CDR bytes
with :mod:`struct` (a few µs per message): the node subscribes raw and
publishes the bytes as they are.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

from . import codecs
from ..schema import MASS_MATRIX_DIMS


class DecodedJointState(NamedTuple):
    """The fields of a JointState the node uses."""

    sec: int
    nanosec: int
    frame_id: str
    name: list[str]
    position: Sequence[float]
    velocity: Sequence[float]
    effort: Sequence[float]


class JointStateDecoder:
    """
    Decode serialised sensor_msgs/msg/JointState (plain CDR, either byte order).

    The layout of a message (frame_id, names, array lengths) is parsed once
    and reused while messages keep it.  Raises ValueError for bytes that are
    not a JointState.
    """

    def __init__(self) -> None:
        self._cache = codecs.LayoutCache(codecs.JOINT_STATE)
        self._fields: dict[int, tuple] = {}

    def decode(self, data: bytes) -> DecodedJointState:
        """Stamp, frame_id, names, positions, velocities and efforts of one message."""
        layout, values = self._cache.layout(data)
        fields = self._fields.get(id(layout))
        if fields is None or fields[0] is not layout:
            fields = self._fields[id(layout)] = (
                layout, layout.fixed['header.frame_id'], list(layout.fixed['name']),
                *(layout.item(path) for path in ('header.stamp.sec', 'header.stamp.nanosec',
                                                 'position', 'velocity', 'effort')))
            if len(self._fields) > 2 * self._cache.limit:
                self._fields = {id(layout): fields}
        _, frame_id, names, sec, nanosec, position, velocity, effort = fields
        return DecodedJointState(values[sec], values[nanosec], frame_id, names,
                                 values[position], values[velocity], values[effort])


class OutputEncoder:
    """
    The node's output messages encoded straight to CDR bytes, ready to publish.

    ``Publisher.publish`` takes serialised bytes as they are; packing them
    with the layouts' :class:`~.codecs.Packer` (one head per sample shared
    by the terms, which differ only in ``effort``) costs a fraction of
    filling and converting rclpy messages.  Padding is zero.
    """

    #: frame_ids whose packers are kept.
    FRAMES = 16

    def __init__(self, joint_names: Sequence[str], terms: Sequence[str]) -> None:
        self.joint_names = list(joint_names)
        self.terms = tuple(terms)
        self.n = len(joint_names)
        self._matrix = codecs.matrix_layout(self.n, MASS_MATRIX_DIMS).packer()
        self._matrix_head = self._matrix.head()
        self._packers: dict[str, codecs.Packer] = {}

    def _packer(self, frame_id: str) -> codecs.Packer:
        packer = self._packers.get(frame_id)
        if packer is None:
            n = self.n
            packer = codecs.joint_state_layout(frame_id, self.joint_names, n, n, n).packer()
            if len(self._packers) < self.FRAMES:
                self._packers[frame_id] = packer
        return packer

    def encode(self, sec: int, nanosec: int, frame_id: str, q: Sequence[float],
               qd: Sequence[float], terms: dict[str, Sequence[float]],
               mass_matrix: Sequence[float]) -> list[bytes]:
        """
        CDR of each term's JointState (in :attr:`terms` order), then of the mass matrix.

        ``sec``, ``nanosec``, ``frame_id``: the input's header; ``q``, ``qd``
        and each term: n floats in model order; ``mass_matrix``: n·n floats,
        row-major.
        """
        packer = self._packer(frame_id)
        head = packer.head(sec, nanosec, q, qd)
        pack = packer.tail.pack
        out = [head + pack(*terms[term]) for term in self.terms]
        out.append(self._matrix_head + self._matrix.tail.pack(*mass_matrix))
        return out

    def encode_matrix(self, values: Sequence[float]) -> bytes:
        """CDR of an n×n Float64MultiArray laid out as the mass matrix (the Coriolis matrix)."""
        return self._matrix_head + self._matrix.tail.pack(*values)

    def encode_external(self, sec: int, nanosec: int, frame_id: str, q: Sequence[float],
                        qd: Sequence[float], tau_ext: Sequence[float]) -> bytes:
        """CDR of ``external_torque``: the JointState of the terms with ``effort`` = τ_ext."""
        packer = self._packer(frame_id)
        return packer.head(sec, nanosec, q, qd) + packer.tail.pack(*tau_ext)


class WrenchEncoder:
    """geometry_msgs/msg/WrenchStamped to CDR bytes, ``frame_id`` fixed (the tip link)."""

    def __init__(self, frame_id: str) -> None:
        self.frame_id = frame_id
        self._packer = codecs.wrench_layout(frame_id).packer()

    def encode(self, sec: int, nanosec: int, wrench: Sequence[float]) -> bytes:
        """CDR of the wrench [f (N); μ (N·m)] stamped ``sec``, ``nanosec``."""
        return self._packer.pack(sec, nanosec, *wrench)
