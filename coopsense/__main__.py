"""`python -m coopsense`: the same application as the `coopsense` console script."""

from coopsense.cli.app import main

main()
