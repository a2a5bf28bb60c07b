"""`python -m nvmp.cli ...`: the same as the `nvmp` command (the supervisor starts its children so)."""

import sys

from nvmp.cli.cli import main

sys.exit(main())
