"""`python -m jaxwheel.cli`: the `jaxwheel` command."""

from . import main


raise SystemExit(main())
