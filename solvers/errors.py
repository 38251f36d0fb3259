"""The one exception family of doasido.

Every error a user can cause or fix derives from :class:`DoAsIDoError`; operators and the batch entry
point catch only this family and show ``str(err)`` as a one-line message. Messages say how to fix the
problem (valid ranges, available names, the command to run).
"""


class DoAsIDoError(Exception):
    """Base class of every expected, user-fixable doasido error."""


class SolverInputError(DoAsIDoError, ValueError):
    """An argument is out of range, has the wrong shape, or contradicts another one."""


class ModelFileError(DoAsIDoError):
    """A body-model or asset file is missing, unreadable, or has the wrong content."""


class TrackingError(DoAsIDoError):
    """The person could not be followed through the footage."""


class FootageError(DoAsIDoError):
    """A source video is missing, empty, unreadable, or too short to use."""


class SceneError(DoAsIDoError):
    """The Blender scene lacks what an action needs (an object, a body, a camera)."""


class OutputError(DoAsIDoError):
    """An output path cannot be written (exists, read-only, bad extension)."""


class Cancelled(Exception):  # noqa: N818 (a request, not an error)
    """The caller asked a long solve to stop (``should_stop`` returned True); nothing is wrong.

    Deliberately not a :class:`DoAsIDoError`: it is never shown as an error message.
    """
