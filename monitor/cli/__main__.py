"""``python -m monitor.cli`` runs ``mpm``."""

import sys

from monitor.cli.main import main

sys.exit(main())
