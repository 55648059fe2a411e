"""The ``kosnet`` command line (see ``kosnet --help``)."""
