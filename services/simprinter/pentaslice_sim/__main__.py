"""``python -m pentaslice_sim``: the same as ``pentaslice-sim``."""

from pentaslice_sim.cli import main

raise SystemExit(main())
