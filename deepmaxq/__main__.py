"""``python -m deepmaxq``: the ``deepmaxq`` command."""

import sys

from deepmaxq.cli import main

sys.exit(main())
