"""``python -m pipeline``: the command-line front door (see ``pipeline.cli``)."""

import sys

from pipeline.cli import main

sys.exit(main())
