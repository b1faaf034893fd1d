"""``python -m swarm`` is the ``swarm`` command."""

import sys

from .cli import main

sys.exit(main())
