"""``python -m template_descriptor`` runs the command-line interface."""

import sys

from .cli import main

sys.exit(main())
