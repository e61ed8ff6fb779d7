"""The errors of the pipeline, each with the exit status the command line gives it.  `str()` of
each is one line for people; the Python API raises them, `pipeline` prints them.

Exit status: 0 all runs ok, 1 some runs failed, 2 bad input or a refused study, 3 an
environment failure (unreachable cluster, damaged file, disk full, ...), 130 interrupted.
"""

from __future__ import annotations

MAX_MESSAGE = 300  # characters of a value quoted in an error message


class PipelineError(Exception):
    """An error the command line reports as one line, exiting with `exit_code`."""

    exit_code = 1


class StudyError(PipelineError):
    """Bad study input: the file (or --set), the key, and what is allowed."""

    exit_code = 2

    def __init__(self, source: str, key: str, message: str):
        self.source, self.key = source, key
        if len(message) > MAX_MESSAGE:  # a huge value quoted in full would bury the line
            message = message[: MAX_MESSAGE // 2] + " ... " + message[-MAX_MESSAGE // 2 :]
        super().__init__(f"{source}: {key}: {message}" if key else f"{source}: {message}")


class StudyLocked(PipelineError):
    """The study folder is being written by another process."""

    exit_code = 2


class UnsafePath(StudyLocked):
    """The study folder cannot be taken: a path in it is a symbolic link (or not a file) that
    the tool did not make, and nothing is written through one."""


class Damaged(PipelineError):
    """A result file that fails its checksum or cannot be read."""

    exit_code = 3


class ClusterUnavailable(PipelineError):
    """The scheduler cannot be reached, the cluster cannot be started, or it was lost."""

    exit_code = 3


class Interrupted(KeyboardInterrupt):
    """A study run stopped by Ctrl-C (or SIGTERM): what finished is kept; `resume` is the
    command that goes on from there.  Exit status 130."""

    exit_code = 130

    def __init__(self, message: str, resume: str = ""):
        super().__init__(message)
        self.resume = resume
