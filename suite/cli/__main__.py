"""``python -m suite.cli`` is ``obsbench``."""

import sys

from suite.cli import main

sys.exit(main())
