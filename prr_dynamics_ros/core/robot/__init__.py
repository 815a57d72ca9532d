"""
What a robot is, independently of how its dynamics are computed.

* :mod:`.chain`: :class:`~.chain.SerialChain` of :class:`~.chain.Joint` and
  :class:`~.chain.Link` (SI units), merging inertials, attaching a payload.
* :mod:`.prr`: the PRR arm of the course report and its test trajectory.
* :mod:`.urdf`: serial chains from URDF text or files.
"""
