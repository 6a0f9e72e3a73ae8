"""`python -m server` is the same as the `hilbench` console script."""

from server.cli import main

raise SystemExit(main())
