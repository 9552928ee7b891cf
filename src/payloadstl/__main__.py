"""Allow ``python -m payloadstl``."""

from payloadstl.cli import main

raise SystemExit(main())
