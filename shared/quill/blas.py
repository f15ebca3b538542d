"""BLAS threading: the many tiny SVDs and solves of training run 10-50x slower when threaded."""

from __future__ import annotations

import contextlib
import functools

__all__ = ["one_blas_thread"]


@functools.cache
def _controller():
    from threadpoolctl import ThreadpoolController

    return ThreadpoolController()


def one_blas_thread() -> contextlib.AbstractContextManager:
    """Context in which BLAS uses one thread (threadpoolctl)."""
    return _controller().limit(limits=1, user_api="blas")
