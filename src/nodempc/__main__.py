"""`python -m nodempc`: the nodempc command (nodempc.commands)."""

from nodempc.commands import main

raise SystemExit(main())
