"""LAPACK's Cholesky routines for the Python passes, loaded on first use.

``scipy.linalg`` takes ~0.7 s to import on the 2-core development machine, as long as
everything else before a solve's first iteration together; the compiled passes never call
these, so a solve that runs natively does not pay for them. Same signatures as
``scipy.linalg.lapack.dpotrf`` / ``dpotrs``.
"""

from __future__ import annotations


def dpotrf(*args, **kwargs):
    from scipy.linalg.lapack import dpotrf as routine

    return routine(*args, **kwargs)


def dpotrs(*args, **kwargs):
    from scipy.linalg.lapack import dpotrs as routine

    return routine(*args, **kwargs)
