"""``python -m skidsim.campaign``: see :func:`skidsim.campaign.cli.main`."""

import sys

from skidsim.campaign.cli import main

sys.exit(main())
