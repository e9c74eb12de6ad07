"""The one error type the model raises for bad parameters or inputs."""

from __future__ import annotations


class ModelParameterError(ValueError):
    """A model parameter (or input) is outside its allowed range.

    The message names the field, the offending value and the allowed range, so a CLI can print it
    as is and exit non-zero.
    """

    def __init__(self, field: str, value: object, allowed: str) -> None:
        self.field = field
        self.value = value
        self.allowed = allowed
        super().__init__(f"invalid {field} = {value!r}: allowed {allowed}")
