"""`python -m rapins_grav.cli ...` is the `rapins-grav` command."""

import sys

from rapins_grav.cli.main import main

sys.exit(main())
