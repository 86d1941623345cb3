"""The workbench's one exception family. Messages say what was wrong and how to fix it."""


class WorkbenchError(Exception):
    """Base class of every error the workbench raises on purpose."""


class SceneError(WorkbenchError):
    """A scene file is missing, malformed or inconsistent."""


class ChartError(WorkbenchError):
    """A parameter point lies outside the explicit chart's domain."""


class ProjectionError(WorkbenchError):
    """Newton projection onto the constraint manifold did not converge."""


class SessionError(WorkbenchError):
    """A session file is missing, malformed, inconsistent, or cannot be written."""


class TimingError(WorkbenchError):
    """A joint path cannot be time-parameterized: degenerate input, or TOPP-RA found no feasible profile."""


class ExportError(WorkbenchError):
    """A session cannot be exported, an export folder is unreadable, or writing would overwrite another export."""


class FileError(WorkbenchError):
    """A file cannot be read safely (missing, not a regular file, too large) or written."""


class UploadError(SessionError):
    """An uploaded session archive is refused: malformed, too large, too many members, or an unsupported format."""


class SmoothingError(WorkbenchError):
    """Smoothing produced no motion that may be kept (it collides or leaves the joint ranges)."""
