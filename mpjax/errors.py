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


def run_script(main, name: str) -> int:
    """Run a script's ``main()`` the way the CLI runs a command: a
    :class:`UserError` becomes one line ``<name>: error: <message>`` on stderr and exit
    status 2, Ctrl-C exit status 130; ``main``'s return value (``None`` = 0) otherwise.
    For ``sys.exit(run_script(main, "fig5_constraints"))`` in experiment scripts."""
    import sys

    try:
        status = main()
    except UserError as err:
        print(f"{name}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(
            f"{name}: interrupted (checkpoints written so far are intact)",
            file=sys.stderr,
        )
        return 130
    return int(status or 0)
