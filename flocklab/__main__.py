"""``python -m flocklab``: the same as the ``flocklab`` console script."""

import sys

try:
    from flocklab.cli import main
except KeyboardInterrupt:  # Ctrl-C while Python imports the command line
    print("flocklab: interrupted", file=sys.stderr)
    sys.exit(130)

sys.exit(main())
