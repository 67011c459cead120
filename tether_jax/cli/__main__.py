"""`python -m tether_jax.cli ...` (the `tether-jax` command)."""

import sys

from . import main

sys.exit(main())
