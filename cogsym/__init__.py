"""cogsym: robust control-barrier-function shared control with operator attention and trust.

The pipeline, one module per step:

    declare       params, robots, system, barriers
    differentiate barriers (HOCBF rows), model (named casadi Functions)
    generate      codegen (C sources, content hash)
    compile/load  compile (cc + cffi), runtime (numeric backends)

Importing cogsym does nothing else: no builds, no environment reads.
"""

__version__ = "0.1.0"
