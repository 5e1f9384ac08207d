"""The hierltl command line (a thin typer layer over :mod:`hierlt`)."""
