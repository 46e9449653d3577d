"""The package's documented error types.

Every problem with user input (files, intrinsics, gripper parameters, options) raises
:class:`InputError`, a :class:`ValueError`, with a message that names the problem.
"""

from __future__ import annotations


class GraspAlignError(Exception):
    """Base class of all errors raised on purpose by graspalign."""


class InputError(GraspAlignError, ValueError):
    """Bad user input: unreadable or corrupt file, wrong shape, invalid parameter."""
