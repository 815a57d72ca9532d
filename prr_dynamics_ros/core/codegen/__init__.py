"""
Straight-line code generated once per robot structure.

* :mod:`.tracing`: scalar arithmetic recorded into straight-line code, run as
  Python on floats or as numpy over batches.
* :mod:`.compiled`: the same code as C, compiled by the system's compiler and
  loaded with ctypes, cached per robot on disk.
"""
