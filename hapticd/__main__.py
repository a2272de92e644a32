"""``python -m hapticd``: the same as the ``hapticd`` command."""

from hapticd.cli.main import main

main()
