"""The ``choreo`` command line: thin commands over the library."""
