"""The ``labrig`` commands, one module each, with the same small face (as pip's ``commands/``):

* ``add_parser(subparsers, parents)``  its sub-parser, with the shared options it takes
  (``parents``: ``labrig.commands.options.parents()``), its own, and ``func=run``
* ``run(args) -> int``                 the command: its exit code (``labrig.errors.ExitCode``);
  bad input raises ``BadInput`` (one line, exit 2), which ``labrig.cli`` reports

No command imports another; what two commands share lives below them (``options``, the
application's modules). Importing a command is cheap: what it runs is imported when it runs.
"""

from __future__ import annotations

from labrig.commands import calibrate, design, emulate, plot, reproduce, runs, slew, sweep, view

# In the order of --help.
COMMANDS = (design, slew, emulate, calibrate, view, runs, plot, reproduce, sweep)

__all__ = ["COMMANDS"]
