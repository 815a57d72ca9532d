"""
Joint velocities and accelerations from sampled positions (and velocities).

* :mod:`.settings`: the estimators' names, sensor-noise defaults, the restart gap.
* :mod:`.offline`: zero-phase estimators over whole recordings, streamed in chunks.
* :mod:`.live`: causal estimators one sample at a time (Kalman filter, differences).
"""
