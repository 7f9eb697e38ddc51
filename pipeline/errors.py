"""User-facing errors: the command line prints them as one message, without a traceback."""


class PipelineError(Exception):
    """A problem with the user's input or configuration.

    `message` says what is wrong (naming the file or key); `hint` says what to do about it.
    """

    def __init__(self, message: str, hint: str = "") -> None:
        super().__init__(message)
        self.message = message
        self.hint = hint

    def __str__(self) -> str:
        return self.message + (f"\n  fix: {self.hint}" if self.hint else "")
