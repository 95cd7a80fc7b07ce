"""``python -m dsbench``: the same command line as ``dsbench``."""

import sys

from dsbench.cli import main

sys.exit(main())
