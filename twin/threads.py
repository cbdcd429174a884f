"""BLAS thread limits (threadpoolctl) for the closed loop and its worker processes.

The loop's products are small (L is N x 6) while the renderer, or the render workers, need the cores:
BLAS threads buy little and starve the renderer on a small machine. The limit is scoped to where the
twin computes (a run, a worker process) instead of an environment variable set for every importer.
"""

from __future__ import annotations


def one_blas_thread():
    """Limit every BLAS library the twin loads (NumPy's, SciPy's and OpenCV's OpenBLAS) to one thread.

    Returns the :class:`threadpoolctl.threadpool_limits` object: use it as a context manager to
    restore the previous limits on exit, or call it once for the rest of a worker process.
    """
    import cv2  # noqa: F401  - each BLAS is loaded first: threadpoolctl limits the loaded libraries only
    import numpy  # noqa: F401
    import scipy.linalg  # noqa: F401
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=1, user_api="blas")


__all__ = ["one_blas_thread"]
