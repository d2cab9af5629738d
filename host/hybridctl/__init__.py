"""hybridctl: teach a hybrid soft-rigid robot once, repeat the skill in new scenes."""

import os as _os

# One BLAS thread unless the user says otherwise. The numerical work here is tall, thin
# matrix products (trajectory samples x keypoints) that gain little from a second thread,
# while OpenBLAS workers spin after each call and take the core that the 50 Hz loop, the
# board emulator and the camera thread need; on a 2-core machine with other load, two
# BLAS threads made the transport slower and its timing twice as noisy (docs/benchmarks-history.md, bench_transport).
# This only takes effect when hybridctl is imported before numpy.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")

__version__ = "0.1.0"
