"""``python -m flocklab``: the same as the ``flocklab`` console script."""

import sys

from flocklab.cli import main

sys.exit(main())
