"""The one exception type a user sees: bad input, missing or corrupt files.

The CLI catches :class:`UserError` and prints ``mpjax: error: <message>`` with exit
status 2, never a traceback. Library code raises it *before* handing values to JAX,
naming the bad value.
"""


class UserError(ValueError):
    """Bad input from the user (a value, a file, a config key), named in the message."""


def require(condition: bool, message: str) -> None:
    """Raise :class:`UserError` with ``message`` unless ``condition`` holds."""
    if not condition:
        raise UserError(message)
