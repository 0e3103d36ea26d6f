"""The project's own error types. The CLI turns every one into one line on stderr and exit 2."""


class MocapfillError(Exception):
    """Base of every error a user can cause; its message is one line that names the file or option."""


class InputError(MocapfillError):
    """A file that cannot be read, or whose content cannot be used."""

    def __init__(self, path, problem):
        self.path = str(path)
        self.problem = str(problem).splitlines()[0] if str(problem) else "unreadable"
        super().__init__(f"{self.path}: {self.problem}")


class UsageError(MocapfillError):
    """An option or combination of options that cannot work."""


class MethodError(MocapfillError):
    """A method cannot run on the data it was given (says what to change)."""


class OutputError(MocapfillError):
    """An output that cannot be written (full disk, read-only folder, a directory in its place)."""

    def __init__(self, path, problem):
        self.path = str(path)
        super().__init__(f"{self.path}: cannot be written ({problem})")


class InternalError(Exception):
    """A bug met while running one task (one file's repair, one benchmark cell), carried as one
    line so that the other tasks go on. Not a MocapfillError: it is not the user's doing."""

    @classmethod
    def of(cls, exc: BaseException) -> "InternalError":
        text = str(exc).splitlines()[0] if str(exc) else ""
        return cls(f"internal error ({type(exc).__name__}: {text})")
