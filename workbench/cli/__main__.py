"""``python -m workbench.cli`` runs the `workbench` command."""

import sys

from workbench.cli import main

sys.exit(main())
