"""``python -m pentaslice_agent``: the same as the ``pentaslice-agent`` command."""

import sys

from pentaslice_agent.cli import main

sys.exit(main())
