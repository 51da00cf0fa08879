"""``python -m vitac`` is the ``vitac`` command."""
from vitac.cli import main

raise SystemExit(main())
