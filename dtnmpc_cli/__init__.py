"""dtnmpc: discrete-time nonlinear MPC and feedback-linearisation control from a TOML plant file.

The library's entry points are in :mod:`dtnmpc_cli.pipeline`; the command line
is :mod:`dtnmpc_cli.cli`.
"""

__all__ = ["__version__"]

#: The package version, as ``dtnmpc --version`` prints it.
__version__ = "0.4.1"
