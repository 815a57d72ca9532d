"""
What measured joint efforts tell beyond the model: external torques, collisions, wrenches.

* :mod:`.external`: τ_ext from measured effort, sample by sample and chunk by chunk.
* :mod:`.observer`: the generalized-momentum observer.
* :mod:`.collision`: the collision flag (filtered thresholds with persistence).
* :mod:`.lag`: the first-order lag both of them discretise.
"""
