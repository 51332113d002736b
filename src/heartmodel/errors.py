"""Error types that carry the case and stage a failure belongs to."""


class StageError(RuntimeError):
    """A failure of one stage for one case, with a message meant for the user."""

    def __init__(self, message: str, case: str | None = None, stage: str | None = None):
        self.reason = message
        self.case = case
        self.stage = stage
        super().__init__(self.describe())

    def describe(self) -> str:
        where = " ".join(p for p in (
            f"case '{self.case}'" if self.case else "",
            f"stage '{self.stage}'" if self.stage else "") if p)
        return f"{where}: {self.reason}" if where else self.reason


class InputError(StageError):
    """The input data of a case is unreadable or unusable."""


def itk_message(exc: Exception) -> str:
    """The useful line of an ITK/SimpleITK exception (after 'Description:', else the last)."""
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    for line in lines:
        if "description" in line.lower():
            return line.split(":", 1)[-1].strip()
    return lines[-1] if lines else type(exc).__name__
