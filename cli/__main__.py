"""``python -m cli``: the ``weedscout`` command."""

import sys

from cli.main import main

sys.exit(main())
