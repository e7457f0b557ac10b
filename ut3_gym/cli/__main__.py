"""``python -m ut3_gym.cli``: the ``ut3-gym`` command."""

from ut3_gym.cli.app import main

raise SystemExit(main())
