"""
The I/O layer: messages as bytes, and bags, read and written.

* :mod:`.codecs`: the CDR layouts of the package's messages, described once.
* :mod:`.messages`: the live node's per-message codecs.
* :mod:`.bags`: JointState streams in and out of bags (:mod:`.rosbags_fast`
  is the one adapter of rosbags' private API).
* :mod:`.bag_writer`: the one rosbag2 bag writer.
* :mod:`.sinks`, :mod:`.parquet`: per-sample outputs of offline runs (CSV, Parquet).
* :mod:`.trajectory_csv`: joint trajectories as CSV (excitation trajectories, played).

The topics, terms, units and drop reasons are :mod:`prr_dynamics_ros.schema`'s.
"""
