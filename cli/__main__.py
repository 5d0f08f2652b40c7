"""`python -m cli`: the same application as the `coopsense` console script."""

from cli.app import main

main()
