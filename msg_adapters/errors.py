"""Errors raised by the message adapters."""


class DecodeError(ValueError):
    """A message is structurally unusable (missing field, wrong datatype, truncated data, ...)."""
