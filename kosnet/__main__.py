"""``python -m kosnet`` is the ``kosnet`` command."""

import sys

from kosnet.cli.main import main

sys.exit(main())
