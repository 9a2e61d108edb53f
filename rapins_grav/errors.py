"""The exceptions user-facing code raises: InputError for bad input, RunFailed for a run without a valid result.

The CLI turns an InputError into a single line on stderr and exit status 2. Its message is one sentence that names
the file, the key (or time and position) and what was expected.
"""


class InputError(ValueError):
    """Invalid configuration, data file or request. `str(err)` is the one-sentence message for the user."""

    def __init__(self, message: str, *, file: str | None = None, key: str | None = None):
        self.file = file
        self.key = key
        where = ""
        if file and key:
            where = f"{file}: key '{key}': "
        elif file:
            where = f"{file}: "
        elif key:
            where = f"key '{key}': "
        super().__init__(where + message)


class RunFailed(RuntimeError):
    """A run that cannot give a valid result (a diverged or non-finite estimate). The CLI prints `str(err)` as one
    line and exits with status 1; a sweep records the run as failed with this message."""
