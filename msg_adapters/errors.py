"""The one error type of the message adapters."""


class MessageError(ValueError):
    """A message cannot be converted: the text says which field and why."""
