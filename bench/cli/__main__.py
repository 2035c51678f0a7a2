"""`python -m bench.cli.main`: the same entry point as `dualnet-bench`."""

from bench.cli.main import main

raise SystemExit(main())
