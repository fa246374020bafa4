"""``python -m fakevehicle``."""

from fakevehicle.cli import main

raise SystemExit(main())
