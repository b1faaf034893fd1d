"""The one exception type for a problem with the user's input.

Library code (sweep files, results tables, training arguments...) raises ``UserError``
where the input, not the program, is wrong; the ``swarm`` command prints its message on
one line and exits with status 2. It lives here, not in ``swarm.cli``, so that library
modules need not import the command line, and so that there is one class object even
when ``swarm.cli`` runs as ``__main__``.
"""


class UserError(Exception):
    """A problem with the user's input: reported on one line, exit status 2."""
