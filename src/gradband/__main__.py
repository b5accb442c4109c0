"""``python -m gradband`` is the ``gradband`` command."""

from gradband.cli.main import main

raise SystemExit(main())
