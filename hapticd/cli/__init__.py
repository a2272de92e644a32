"""The ``hapticd`` command line (click): thin commands that parse, call and print."""
