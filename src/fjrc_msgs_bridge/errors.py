class MessageRejected(ValueError):
    """A message failed validation; ``check`` names the failed check (stable, for counters)."""

    def __init__(self, check: str, detail: str) -> None:
        super().__init__(f"{check}: {detail}")
        self.check = check
        self.detail = detail
