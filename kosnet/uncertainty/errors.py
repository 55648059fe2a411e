"""Errors and warnings of the finite-difference uncertainty code."""

from __future__ import annotations

from kosnet.errors import KosnetError

__all__ = ["UncertaintyError", "NoInformationWarning"]


class UncertaintyError(KosnetError):
    """Bad input to :mod:`kosnet.uncertainty`: a target index, step, sigma or information matrix.

    Like every :class:`~kosnet.errors.KosnetError` it is a ``ValueError`` and carries ``.field``.
    """


class NoInformationWarning(UserWarning):
    """The image does not change when the target moves (outside the image, or fully hidden).

    :func:`~kosnet.uncertainty.pose_information` then returns a zero matrix; filter this category with
    ``warnings.simplefilter("ignore", NoInformationWarning)`` when that is expected (data generation).
    """
