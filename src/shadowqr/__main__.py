"""``python -m shadowqr``: the command line, as the ``shadowqr`` script."""
from .cli import main

if __name__ == "__main__":      # a worker process importing this module must not run the CLI
    raise SystemExit(main())
