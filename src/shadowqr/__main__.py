"""``python -m shadowqr``: the command line, as the ``shadowqr`` script."""
from .cli import main

raise SystemExit(main())
