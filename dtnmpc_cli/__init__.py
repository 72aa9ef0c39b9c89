"""dtnmpc: discrete-time nonlinear MPC and feedback-linearisation control from a TOML plant file.

The library's entry points are in :mod:`dtnmpc_cli.pipeline`; the command line
is :mod:`dtnmpc_cli.cli`.
"""

__all__ = ["__version__"]


def __getattr__(name: str) -> str:
    """``__version__``: the installed distribution's version (pyproject.toml is its one source).

    Read on first use, so that importing the package does not pay for importlib.metadata.
    """
    if name == "__version__":
        from importlib.metadata import PackageNotFoundError, version  # start-up time: only when asked

        try:
            return version("dtnmpc")
        except PackageNotFoundError:  # a source tree that was never installed
            return "0+unknown"
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
