"""
The one schema of the package's inputs and outputs, shared by every layer.

What the node publishes, what ``process_bag`` writes and what the tools read
is described here and nowhere else: the per-joint output terms and when each
is published, the topic names and their namespace, the message types, the
units, and the reasons a sample is dropped (the same wording live and
offline).

Adding an output term means adding a :class:`Term` to :data:`TERMS` and the
field of the same name to :class:`~prr_dynamics_ros.core.dynamics.kernels.Dynamics`
(the computation); the node, the bag writer, the CSV, Parquet and plot
columns follow from this list.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Callable, Sequence


@dataclass(frozen=True)
class Term:
    """
    One per-joint output: a sensor_msgs/JointState whose ``effort`` is the term.

    ``name`` is the topic's last part (``~/<name>``) and the
    :class:`~prr_dynamics_ros.core.dynamics.kernels.Dynamics` field; ``label`` is its
    short name in figures and legends; ``description`` says what it is;
    ``published`` says, for a model, whether the term is output.
    """

    name: str
    label: str
    description: str
    published: Callable[[object], bool] = lambda model: True


def has_friction(model: object) -> bool:
    """Whether any joint of ``model`` (a RobotModel) has viscous, Coulomb or offset friction."""
    return any(joint.damping or joint.friction or joint.offset for joint in model.chain.joints)


#: Per-joint output terms, in publishing order.  τ = inertia + coriolis + gravity + friction.
TERMS: tuple[Term, ...] = (
    Term('torque', 'torque τ',
         'τ, the joint torque (force for a prismatic joint) of the motion'),
    Term('inertia', 'inertia B(q)q̈', 'B(q)·q̈, the inertia term'),
    Term('coriolis', 'Coriolis/centrifugal C(q, q̇)q̇',
         'C(q, q̇)·q̇, the centrifugal and Coriolis term'),
    Term('gravity', 'gravity G(q)', 'G(q), the gravity term'),
    Term('friction', 'friction',
         'viscous, Coulomb and offset friction; published when the model has friction',
         has_friction),
)
TERM_NAMES: tuple[str, ...] = tuple(term.name for term in TERMS)

#: A term of the live node only, published on ``~/wrench_torque`` (JointState, like the
#: others) while a known wrench applies (``~/tool_wrench``, geometry_msgs/WrenchStamped: the
#: wrench the environment applies to the robot, at the origin of the link ``frame_id`` and in
#: its frame).  It is −Jᵀ·w, and τ on ``~/torque`` includes it: τ = τ_rnea − Jᵀ·w, as
#: Pinocchio's ``rnea(..., fext)``; so does the model torque of τ_ext, which is what the
#: environment applies beyond w.  Not a field of Dynamics: the motion alone does not give it.
WRENCH_TORQUE = Term('wrench_torque', 'known wrench −Jᵀw',
                     '−Jᵀ·w, the joint effort of the known wrench w applied to the robot; '
                     'published while a ~/tool_wrench applies', lambda model: False)
TOOL_WRENCH = 'tool_wrench'
WRENCH_TYPE = 'geometry_msgs/msg/WrenchStamped'


def published_terms(model: object) -> list[str]:
    """Names of the terms output for ``model``, in publishing order."""
    return [term.name for term in TERMS if term.published(model)]


# ------------------------------------------------------------------ topics and types

#: Input topic: relative, so it can be remapped; its absolute default in bags.
JOINT_STATES = 'joint_states'
JOINT_STATES_BAG = '/joint_states'
#: Namespace of the outputs with the default node name
#: (``~/torque`` → ``/inverse_dynamics/torque``).
OUTPUT_NAMESPACE = '/inverse_dynamics'
#: The mass matrix output: a std_msgs/Float64MultiArray, row-major, ``layout.dim``
#: labelled ``rows`` and ``cols``.
MASS_MATRIX = 'mass_matrix'
MASS_MATRIX_DIMS = ('rows', 'cols')

#: History depths of the node's input subscription and output publishers (keep last),
#: also the offered QoS that recordings and process_bag write for those topics.
INPUT_QOS_DEPTH = 1000
OUTPUT_QOS_DEPTH = 1000

JOINT_STATE_TYPE = 'sensor_msgs/msg/JointState'
MASS_MATRIX_TYPE = 'std_msgs/msg/Float64MultiArray'
#: The Coriolis matrix C(q, q̇) (Christoffel symbols; C·q̇ is the coriolis term), an optional
#: output of the node (``publish_coriolis_matrix``): laid out as the mass matrix.
CORIOLIS_MATRIX = 'coriolis_matrix'


def output_topic(name: str, namespace: str = OUTPUT_NAMESPACE) -> str:
    """Absolute topic of output ``name`` (a term or ``mass_matrix``) under ``namespace``."""
    return f'{namespace.rstrip("/")}/{name}'


def output_types(terms: Sequence[str]) -> list[tuple[str, str]]:
    """(name, message type) of every output for the published ``terms``, in publishing order."""
    return [(term, JOINT_STATE_TYPE) for term in terms] + [(MASS_MATRIX, MASS_MATRIX_TYPE)]


def namespace_of(topics: Sequence[str]) -> list[str]:
    """Namespaces under which ``topics`` hold a complete set of outputs (torque and B)."""
    found = []
    for topic in topics:
        namespace, _, name = topic.rpartition('/')
        if name == 'torque' and f'{namespace}/{MASS_MATRIX}' in topics:
            found.append(namespace or '/')
    return sorted(found)


# ------------------------------------------------------------------- measured effort

@dataclass(frozen=True)
class EffortOutput:
    """
    An output published only when the input's ``effort`` holds the model's joints.

    Not a :class:`Term` of the dynamics: it compares the model with the
    measured effort (:mod:`prr_dynamics_ros.core.effort.external`).  ``name`` is
    the topic's last part (``~/<name>``), ``msgtype`` its message type,
    ``label`` its short name in figures, ``description`` what it holds.
    """

    name: str
    msgtype: str
    label: str
    description: str


WRENCH_STAMPED_TYPE = 'geometry_msgs/msg/WrenchStamped'
BOOL_TYPE = 'std_msgs/msg/Bool'
#: τ_ext per joint: a JointState like the terms (names, q, q̇), ``effort`` = τ_ext.
EXTERNAL_TORQUE = 'external_torque'
#: The contact wrench at the tip link that best explains τ_ext (frame_id: the tip link).
EXTERNAL_WRENCH = 'external_wrench'
#: The collision flag (core.effort.collision.CollisionDetector); published on every change,
#: live and by process_bag (with collision thresholds given).
COLLISION = 'collision'
EFFORT_OUTPUTS: tuple[EffortOutput, ...] = (
    EffortOutput(EXTERNAL_TORQUE, JOINT_STATE_TYPE, 'external τ_ext',
                 'τ_ext = τ_model − τ_measured, the joint torques the environment applies'),
    EffortOutput(EXTERNAL_WRENCH, WRENCH_STAMPED_TYPE, 'tip wrench',
                 'the wrench at the tip link origin, in the tip link frame, from τ_ext = Jᵀw '
                 'by damped least squares'),
    EffortOutput(COLLISION, BOOL_TYPE, 'collision',
                 'true from when a joint\'s filtered |τ_ext| has exceeded its threshold for '
                 'collision_duration until every joint has been below for collision_hold; on '
                 'every change'),
)
#: The effort outputs process_bag writes (the collision flag with collision thresholds).
OFFLINE_EFFORT_OUTPUTS: tuple[str, ...] = (EXTERNAL_TORQUE, EXTERNAL_WRENCH, COLLISION)


def effort_types(names: Sequence[str]) -> list[tuple[str, str]]:
    """(name, message type) of the effort outputs ``names``, in :data:`EFFORT_OUTPUTS` order."""
    return [(out.name, out.msgtype) for out in EFFORT_OUTPUTS if out.name in names]


# ------------------------------------------------------------------------------ units

#: Unit of a generalized force by joint type.
FORCE_UNITS = {'prismatic': 'N', 'revolute': 'N·m', 'continuous': 'N·m'}
#: Units of q, q̇, q̈ by joint type.
MOTION_UNITS = {
    'prismatic': ('m', 'm/s', 'm/s²'),
    'revolute': ('rad', 'rad/s', 'rad/s²'),
    'continuous': ('rad', 'rad/s', 'rad/s²'),
}


def force_unit(joint_type: str) -> str:
    """Return the unit of a term at a joint of ``joint_type`` (``N`` or ``N·m``)."""
    return FORCE_UNITS.get(joint_type, 'N or N·m')


# ------------------------------------------------------------------------ drop reasons

class Drop(enum.IntEnum):
    """
    Why a sample was not used, live and offline (``OK``: it was).

    The integer codes mark samples in arrays (offline); :attr:`reason` is
    the wording of every log line, summary and diagnostic.  Two are the live
    node's only: ``OVERLOAD``, a message that arrived while the node was too
    far behind to take it (its backlog of input was full: the oldest waiting
    message is dropped), and ``INTERNAL_ERROR``, a sample whose processing
    raised an unexpected exception (logged with its type and message).
    ``HELD``: a sample whose values all repeat the sample's before on a new
    stamp while the joints move (a driver that sends its last values again
    when no new ones came; :mod:`.core.estimation.held`): its stamp is not
    the time of its values.
    """

    OK = 0
    UNDECODABLE = 1
    MISMATCHED_LENGTHS = 2
    DUPLICATE_JOINT = 3
    MISSING_JOINT = 4
    NOT_FINITE = 5
    NON_INCREASING_STAMP = 6
    NOT_FINITE_RESULT = 7
    OVERLOAD = 8
    INTERNAL_ERROR = 9
    HELD = 10

    @property
    def reason(self) -> str:
        """Return the reason in words."""
        return _REASONS[self]


_REASONS = {
    Drop.OK: 'kept',
    Drop.UNDECODABLE: 'undecodable message',
    Drop.MISMATCHED_LENGTHS: 'mismatched array lengths',
    Drop.DUPLICATE_JOINT: 'duplicate joint name',
    Drop.MISSING_JOINT: 'missing joint',
    Drop.NOT_FINITE: 'NaN or inf value',
    Drop.NON_INCREASING_STAMP: 'stamp does not increase',
    Drop.NOT_FINITE_RESULT: 'non-finite result',
    Drop.OVERLOAD: 'overload',
    Drop.INTERNAL_ERROR: 'internal error',
    Drop.HELD: 'held sample',
}
#: Every reason a sample is dropped, in the order summaries list them.
DROP_REASONS: tuple[Drop, ...] = tuple(d for d in Drop if d is not Drop.OK)
